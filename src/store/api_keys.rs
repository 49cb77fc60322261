//! The `tenants` and `api_keys` tables, and the server secret the keys' HMACs are taken under
//! (`DATA_DIR/auth.secret`; see [`crate::auth`]).

use std::path::Path;

use sqlx::{Any, AnyPool, Transaction};

use super::{file_error, now, StoreError};
use crate::auth::{self, NewKey, Role};

/// A key as stored (never the key itself).
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow, serde::Serialize)]
pub struct KeyRow {
    pub id: String,
    pub tenant: String,
    pub role: Role,
    #[serde(skip)]
    pub secret_hmac: String,
    pub created_at: String,
    pub revoked_at: Option<String>,
}

/// The server secret in `data_dir/auth.secret` (64 hex digits), made (mode 0600) if missing.
pub fn server_secret(data_dir: &Path) -> Result<Vec<u8>, StoreError> {
    let path = data_dir.join("auth.secret");
    match std::fs::read_to_string(&path) {
        Ok(text) => auth::unhex(text.trim())
            .filter(|s| s.len() == auth::SECRET_BYTES)
            .ok_or_else(|| StoreError::Corrupt(format!("{} is not {} hex bytes", path.display(), auth::SECRET_BYTES))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let secret = auth::generate_server_secret();
            let mut options = std::fs::OpenOptions::new();
            options.write(true).create_new(true);
            #[cfg(unix)]
            std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
            match options.open(&path) {
                Ok(mut file) => {
                    use std::io::Write;
                    file.write_all(super::files::hex(&secret).as_bytes())
                        .and_then(|()| file.sync_all())
                        .map_err(file_error(&path))?;
                    Ok(secret.to_vec())
                }
                // Another process made it first: read theirs.
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => server_secret(data_dir),
                Err(e) => Err(file_error(&path)(e)),
            }
        }
        Err(e) => Err(file_error(&path)(e)),
    }
}

/// Store a new key for `tenant` (made if new) with `role`.
pub async fn insert(
    pool: &AnyPool,
    tenant: &str,
    role: Role,
    key: &NewKey,
    server_secret: &[u8],
) -> Result<KeyRow, StoreError> {
    let mut tx = pool.begin().await?;
    sqlx::query("INSERT INTO tenants (name, created_at) VALUES ($1, $2) ON CONFLICT (name) DO NOTHING")
        .bind(tenant)
        .bind(now())
        .execute(&mut *tx)
        .await?;
    let row = sqlx::query_as(
        "INSERT INTO api_keys (id, tenant, role, secret_hmac, created_at) VALUES ($1, $2, $3, $4, $5) RETURNING *",
    )
    .bind(&key.id)
    .bind(tenant)
    .bind(role.as_str())
    .bind(key.secret_hmac(server_secret))
    .bind(now())
    .fetch_one(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(row)
}

/// Serialise `tenant`'s quota checks until `tx` ends. The quota checks are in the statements
/// that insert a dataset or job. SQLite runs one writer at a time, so they are exact there as
/// they are. PostgreSQL runs them under READ COMMITTED, where two transactions of one tenant
/// would both see the count before either insert: a transaction-scoped advisory lock on the
/// tenant's name makes the second wait for the first to commit.
pub async fn lock_tenant_quotas(tx: &mut Transaction<'_, Any>, tenant: &str) -> Result<(), StoreError> {
    if tx.backend_name() == "PostgreSQL" {
        sqlx::query("SELECT CAST(1 AS BIGINT) FROM (SELECT pg_advisory_xact_lock(hashtext($1))) AS locked")
            .bind(tenant)
            .execute(&mut **tx)
            .await?;
    }
    Ok(())
}

pub async fn get(pool: &AnyPool, id: &str) -> Result<Option<KeyRow>, StoreError> {
    Ok(sqlx::query_as("SELECT * FROM api_keys WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await?)
}

/// Every key (of one tenant, if given), oldest first.
pub async fn list(pool: &AnyPool, tenant: Option<&str>) -> Result<Vec<KeyRow>, StoreError> {
    Ok(
        sqlx::query_as("SELECT * FROM api_keys WHERE ($1 IS NULL OR tenant = $1) ORDER BY created_at, id")
            .bind(tenant)
            .fetch_all(pool)
            .await?,
    )
}

/// Revoke a key; `None` if there is no such key, its row (revoked now or before) otherwise.
pub async fn revoke(pool: &AnyPool, id: &str) -> Result<Option<KeyRow>, StoreError> {
    sqlx::query("UPDATE api_keys SET revoked_at = $2 WHERE id = $1 AND revoked_at IS NULL")
        .bind(id)
        .bind(now())
        .execute(pool)
        .await?;
    get(pool, id).await
}
