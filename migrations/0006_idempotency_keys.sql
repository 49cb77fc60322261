-- The first answer to a POST that carried an Idempotency-Key, per route and key: a retry with
-- the same key and request gets it again, and creates nothing. Written in the transaction that
-- creates the dataset or job, so a key never names a half-made resource.
CREATE TABLE idempotency_keys (
    route           TEXT NOT NULL,      -- 'POST /v1/datasets', 'POST /v1/jobs'
    key             TEXT NOT NULL,
    request_sha256  TEXT NOT NULL,      -- what the request asked for (query and body)
    status          INTEGER NOT NULL,   -- the first answer's status
    response        TEXT NOT NULL,      -- and its JSON body
    location        TEXT,               -- and its Location header
    created_at      TEXT NOT NULL,
    PRIMARY KEY (route, key)
);
