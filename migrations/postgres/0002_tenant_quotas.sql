-- A tenant's own quotas (`bopah tenants quota`), in place of the server's `--tenant-max-*`
-- flags. A NULL column keeps the server's value for that quota.
CREATE TABLE tenant_quotas (
    tenant           TEXT PRIMARY KEY REFERENCES tenants (name),
    max_bytes        BIGINT CHECK (max_bytes >= 0),
    max_datasets     BIGINT CHECK (max_datasets >= 0),
    max_active_jobs  BIGINT CHECK (max_active_jobs >= 0),
    max_steps        BIGINT CHECK (max_steps >= 0),
    updated_at       TEXT NOT NULL
);
