-- A running job's speed and expected end, written with its progress (NULL until a second
-- progress report of the attempt gives a rate; reset when the job is claimed or requeued).
ALTER TABLE jobs ADD COLUMN progress_steps_per_second REAL;
ALTER TABLE jobs ADD COLUMN progress_eta_seconds REAL;
