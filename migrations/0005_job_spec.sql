-- A job's validated spec as JSON (`{"tabular": {...}}` or `{"continuous": {...}}`, every
-- default resolved), written once at submission: the worker runs it as accepted, even if a
-- later version changes a default. NULL for jobs submitted before this migration; their
-- params are validated again when they run.
ALTER TABLE jobs ADD COLUMN spec TEXT;
