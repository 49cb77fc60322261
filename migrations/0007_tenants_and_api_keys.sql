-- Tenants and their API keys (`bopah keys create|list|revoke`). Every dataset, job and policy
-- belongs to a tenant; rows from before tenants existed, and everything made with
-- `--auth none`, belong to the tenant 'default'.

CREATE TABLE tenants (
    name        TEXT PRIMARY KEY,        -- [a-z0-9][a-z0-9_-]{0,62}
    created_at  TEXT NOT NULL
);
INSERT INTO tenants (name, created_at) VALUES ('default', strftime('%Y-%m-%dT%H:%M:%fZ', 'now'));

-- An API key is `bopah_<id>_<secret>`: `id` finds the row, and only the HMAC-SHA256 of the
-- secret under the server's secret (DATA_DIR/auth.secret) is stored.
CREATE TABLE api_keys (
    id           TEXT PRIMARY KEY,       -- 16 hex digits, public
    tenant       TEXT NOT NULL REFERENCES tenants (name),
    role         TEXT NOT NULL CHECK (role IN ('admin', 'member', 'reader')),
    secret_hmac  TEXT NOT NULL,          -- hex
    created_at   TEXT NOT NULL,
    revoked_at   TEXT                    -- set once by `keys revoke`; the key is refused from then on
);
CREATE INDEX api_keys_by_tenant ON api_keys (tenant);

-- (No REFERENCES on these: SQLite cannot add a foreign-key column with a default to a table
-- that has rows. The API only ever writes a caller's own tenant.)
ALTER TABLE datasets ADD COLUMN tenant TEXT NOT NULL DEFAULT 'default';
ALTER TABLE jobs ADD COLUMN tenant TEXT NOT NULL DEFAULT 'default';
ALTER TABLE policies ADD COLUMN tenant TEXT NOT NULL DEFAULT 'default';
CREATE INDEX datasets_by_tenant ON datasets (tenant, created_at);
CREATE INDEX jobs_by_tenant ON jobs (tenant, seq);
CREATE INDEX policies_by_tenant ON policies (tenant, created_at);

-- Idempotency keys are per tenant: one tenant's key never answers another's request.
CREATE TABLE idempotency_keys_by_tenant (
    tenant          TEXT NOT NULL DEFAULT 'default',
    route           TEXT NOT NULL,
    key             TEXT NOT NULL,
    request_sha256  TEXT NOT NULL,
    status          INTEGER NOT NULL,
    response        TEXT NOT NULL,
    location        TEXT,
    created_at      TEXT NOT NULL,
    PRIMARY KEY (tenant, route, key)
);
INSERT INTO idempotency_keys_by_tenant (tenant, route, key, request_sha256, status, response, location, created_at)
    SELECT 'default', route, key, request_sha256, status, response, location, created_at FROM idempotency_keys;
DROP TABLE idempotency_keys;
ALTER TABLE idempotency_keys_by_tenant RENAME TO idempotency_keys;
