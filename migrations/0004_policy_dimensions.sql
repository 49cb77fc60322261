-- A continuous policy's vector sizes get columns of their own; until now they were stored in
-- `states` and `actions`. Tabular rows keep observation_dim and action_dim NULL; continuous rows
-- store 0 in states and actions, as continuous datasets do.
ALTER TABLE policies ADD COLUMN observation_dim INTEGER;
ALTER TABLE policies ADD COLUMN action_dim INTEGER;
UPDATE policies SET observation_dim = states, action_dim = actions, states = 0, actions = 0
WHERE kind = 'continuous';
