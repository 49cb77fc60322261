-- A claim is a lease: the worker that claimed a job holds `lease_token` until
-- `lease_expires_at` (RFC 3339, UTC) and renews it while the job runs. Progress, the result and
-- the final status are written only under the token, so a worker whose lease expired and was
-- taken over cannot write a late result. `worker` names the holder (host:pid/index), for
-- people reading the table. NULL for jobs not running.
ALTER TABLE jobs ADD COLUMN lease_token TEXT;
ALTER TABLE jobs ADD COLUMN lease_expires_at TEXT;
ALTER TABLE jobs ADD COLUMN worker TEXT;
