-- Continuous datasets (vector states and actions): their dimensions. Tabular rows keep
-- observation_dim and action_dim NULL; continuous rows store 0 in states and actions.
ALTER TABLE datasets ADD COLUMN observation_dim INTEGER;
ALTER TABLE datasets ADD COLUMN action_dim INTEGER;
