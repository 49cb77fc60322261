//! The `idempotency_keys` table: the first answer to a POST that carried an `Idempotency-Key`.
//! A creating statement takes an [`IdempotentWrite`] and records the answer in its own
//! transaction; a second request with the key finds it with [`find`].

use sqlx::{Any, AnyPool, Transaction};

use super::{now, StoreError};

/// A key as a request presents it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IdempotencyKey {
    /// Keys are per tenant.
    pub tenant: String,
    pub route: &'static str,
    pub key: String,
    /// SHA-256 of what the request asked for.
    pub request_sha256: String,
}

/// The first answer given under a key.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct StoredAnswer {
    pub request_sha256: String,
    pub status: i64,
    pub response: String,
    pub location: Option<String>,
}

/// The answer to record with a created row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    pub status: u16,
    pub response: String,
    pub location: Option<String>,
}

pub async fn find(pool: &AnyPool, key: &IdempotencyKey) -> Result<Option<StoredAnswer>, StoreError> {
    Ok(sqlx::query_as(
        "SELECT request_sha256, status, response, location FROM idempotency_keys
         WHERE tenant = $1 AND route = $2 AND key = $3",
    )
    .bind(&key.tenant)
    .bind(key.route)
    .bind(&key.key)
    .fetch_optional(pool)
    .await?)
}

/// Record `answer` under `key` inside `tx`; `false` if the key is already taken (another
/// request won the race: roll back and answer from [`find`]).
pub async fn record(tx: &mut Transaction<'_, Any>, key: &IdempotencyKey, answer: &Answer) -> Result<bool, StoreError> {
    let inserted = sqlx::query(
        "INSERT INTO idempotency_keys (tenant, route, key, request_sha256, status, response, location, created_at)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8) ON CONFLICT (tenant, route, key) DO NOTHING",
    )
    .bind(&key.tenant)
    .bind(key.route)
    .bind(&key.key)
    .bind(&key.request_sha256)
    .bind(i64::from(answer.status))
    .bind(&answer.response)
    .bind(&answer.location)
    .bind(now())
    .execute(&mut **tx)
    .await?
    .rows_affected();
    Ok(inserted == 1)
}
