-- bopah's store: uploaded datasets, the job queue, trained policies and job results.
-- Big payloads (the uploaded file, a policy's probability table) live in files under the data
-- directory named by uuid; rows hold metadata, the path and the SHA-256 of the file.
-- Applied once by sqlx::migrate!() at start-up; never edited after release.

-- One uploaded batch dataset.
CREATE TABLE datasets (
    id           TEXT PRIMARY KEY,          -- uuid v4
    name         TEXT NOT NULL,
    kind         TEXT NOT NULL,             -- 'tabular' (continuous kinds come later)
    format       TEXT NOT NULL,             -- 'jsonl' | 'csv', the uploaded file's format
    episodes     INTEGER NOT NULL,
    transitions  INTEGER NOT NULL,
    states       INTEGER NOT NULL,
    actions      INTEGER NOT NULL,
    bytes        INTEGER NOT NULL,          -- size of the uploaded file
    sha256       TEXT NOT NULL,             -- hex digest of the uploaded file
    path         TEXT NOT NULL,             -- file under the data directory, relative
    summary      TEXT NOT NULL,             -- JSON: episode lengths, returns, visit counts
    created_at   TEXT NOT NULL              -- RFC 3339, UTC
);

-- The job queue. Workers claim the oldest queued job in one UPDATE ... RETURNING statement.
-- dataset_id is kept (no foreign key) so a finished job still names its dataset after the
-- dataset is deleted; a dataset cannot be deleted while a queued or running job uses it.
CREATE TABLE jobs (
    seq               INTEGER PRIMARY KEY AUTOINCREMENT,  -- queue order
    id                TEXT NOT NULL UNIQUE,               -- uuid v4
    dataset_id        TEXT NOT NULL,
    algorithm         TEXT NOT NULL,
    params            TEXT NOT NULL,                      -- JSON, as submitted
    seed              INTEGER NOT NULL,
    status            TEXT NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'canceled')),
    progress_step     INTEGER NOT NULL DEFAULT 0,
    progress_total    INTEGER NOT NULL DEFAULT 0,
    progress_message  TEXT NOT NULL DEFAULT '',
    enqueued_at       TEXT NOT NULL,
    started_at        TEXT,
    finished_at       TEXT,
    error_code        TEXT,
    error_message     TEXT,
    attempts          INTEGER NOT NULL DEFAULT 0,         -- times a worker started the job
    cancel_requested  INTEGER NOT NULL DEFAULT 0,
    policy_id         TEXT
);
CREATE INDEX jobs_by_status ON jobs (status, seq);
CREATE INDEX jobs_by_dataset ON jobs (dataset_id, status);

-- A trained policy: written in the same transaction as its job's result.
CREATE TABLE policies (
    id          TEXT PRIMARY KEY,             -- uuid v4
    job_id      TEXT NOT NULL UNIQUE REFERENCES jobs (id),
    dataset_id  TEXT NOT NULL,
    kind        TEXT NOT NULL,                -- 'tabular'
    algorithm   TEXT NOT NULL,
    states      INTEGER NOT NULL,
    actions     INTEGER NOT NULL,
    path        TEXT NOT NULL,                -- the policy file under the data directory
    sha256      TEXT NOT NULL,
    created_at  TEXT NOT NULL
);

-- What a succeeded job reports (alpha map, validation curve and returns), as JSON.
CREATE TABLE job_results (
    job_id  TEXT PRIMARY KEY REFERENCES jobs (id),
    result  TEXT NOT NULL
);
