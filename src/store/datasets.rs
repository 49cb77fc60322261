//! The `datasets` table: one row per accepted upload; the file itself lives under `datasets/`.

use sqlx::{Any, AnyPool, Transaction};

use super::idempotency::{self, Answer, IdempotencyKey};
use super::{api_keys, tenant_quotas};

use super::StoreError;
use crate::config::{Quota, TenantQuotas};
use crate::vocabulary::DatasetKind;

/// A stored dataset's metadata.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct DatasetRow {
    pub id: String,
    pub name: String,
    #[sqlx(try_from = "String")]
    pub kind: DatasetKind,
    pub format: String,
    pub episodes: i64,
    pub transitions: i64,
    pub states: i64,
    pub actions: i64,
    pub bytes: i64,
    pub sha256: String,
    pub path: String,
    /// JSON summary statistics.
    pub summary: String,
    pub created_at: String,
    /// Continuous datasets: vector sizes (NULL for tabular ones).
    pub observation_dim: Option<i64>,
    pub action_dim: Option<i64>,
    /// The tenant it belongs to.
    pub tenant: String,
}

/// What [`insert`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    Inserted,
    /// The idempotency key is already taken (nothing written).
    KeyTaken,
    /// The tenant would be past this quota, whose limit is given (nothing written).
    OverQuota(Quota, i64),
}

/// Register an uploaded dataset whose file is already in place, unless its tenant would then
/// be past its quotas (its own where it has them, `defaults` elsewhere; checked in the
/// inserting statement); with a key, the answer is recorded under it in the same transaction.
pub async fn insert(
    pool: &AnyPool,
    row: &DatasetRow,
    defaults: &TenantQuotas,
    key: Option<(&IdempotencyKey, &Answer)>,
) -> Result<Stored, StoreError> {
    let mut tx = pool.begin().await?;
    api_keys::lock_tenant_quotas(&mut tx, &row.tenant).await?;
    if let Some((key, answer)) = key {
        if !idempotency::record(&mut tx, key, answer).await? {
            return Ok(Stored::KeyTaken);
        }
    }
    if !insert_in(&mut tx, row, defaults).await? {
        // (Read after the insert, which made this transaction SQLite's writer: a read first
        // would make it a reader that cannot then write if another wrote in between.)
        let quotas = tenant_quotas::effective_in(&mut tx, &row.tenant, defaults).await?;
        let (count, bytes): (i64, i64) =
            sqlx::query_as("SELECT COUNT(*), CAST(COALESCE(SUM(bytes), 0) AS BIGINT) FROM datasets WHERE tenant = $1")
                .bind(&row.tenant)
                .fetch_one(&mut *tx)
                .await?;
        return Ok(if count >= quotas.max_datasets {
            Stored::OverQuota(Quota::Datasets, quotas.max_datasets)
        } else {
            debug_assert!(bytes.saturating_add(row.bytes) > quotas.max_bytes);
            Stored::OverQuota(Quota::Bytes, quotas.max_bytes)
        });
    }
    tx.commit().await?;
    Ok(Stored::Inserted)
}

/// `false` (nothing written) if the tenant would be past a quota: its own where it has one
/// (`tenant_quotas`), `defaults` elsewhere.
async fn insert_in(
    tx: &mut Transaction<'_, Any>,
    row: &DatasetRow,
    defaults: &TenantQuotas,
) -> Result<bool, StoreError> {
    let inserted = sqlx::query(
        "INSERT INTO datasets (id, name, kind, format, episodes, transitions, states, actions, bytes, sha256, path, summary, created_at, observation_dim, action_dim, tenant)
         SELECT $1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16
         WHERE (SELECT COUNT(*) FROM datasets WHERE tenant = $16)
                 < COALESCE((SELECT max_datasets FROM tenant_quotas WHERE tenant = $16), $17)
           AND (SELECT CAST(COALESCE(SUM(bytes), 0) AS BIGINT) FROM datasets WHERE tenant = $16)
                 <= COALESCE((SELECT max_bytes FROM tenant_quotas WHERE tenant = $16), $18) - $9",
    )
    .bind(&row.id)
    .bind(&row.name)
    .bind(row.kind.as_str())
    .bind(&row.format)
    .bind(row.episodes)
    .bind(row.transitions)
    .bind(row.states)
    .bind(row.actions)
    .bind(row.bytes)
    .bind(&row.sha256)
    .bind(&row.path)
    .bind(&row.summary)
    .bind(&row.created_at)
    .bind(row.observation_dim)
    .bind(row.action_dim)
    .bind(&row.tenant)
    .bind(defaults.max_datasets)
    .bind(defaults.max_bytes)
    .execute(&mut **tx)
    .await?
    .rows_affected();
    Ok(inserted == 1)
}

pub async fn get(pool: &AnyPool, id: &str) -> Result<Option<DatasetRow>, StoreError> {
    Ok(sqlx::query_as("SELECT * FROM datasets WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await?)
}

/// A page of `tenant`'s datasets, newest first.
pub async fn list(pool: &AnyPool, tenant: &str, limit: i64, offset: i64) -> Result<Vec<DatasetRow>, StoreError> {
    Ok(
        sqlx::query_as("SELECT * FROM datasets WHERE tenant = $1 ORDER BY created_at DESC, id LIMIT $2 OFFSET $3")
            .bind(tenant)
            .bind(limit)
            .bind(offset)
            .fetch_all(pool)
            .await?,
    )
}

/// How many datasets `tenant` has (every tenant's with `None`).
pub async fn count(pool: &AnyPool, tenant: Option<&str>) -> Result<i64, StoreError> {
    Ok(
        sqlx::query_scalar("SELECT COUNT(*) FROM datasets WHERE $1 IS NULL OR tenant = $1")
            .bind(tenant)
            .fetch_one(pool)
            .await?,
    )
}

/// What [`delete_unless_in_use`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeleteOutcome {
    /// Deleted; the file at this relative path is now unreferenced.
    Deleted {
        path: String,
    },
    NotFound,
    /// A queued or running job uses the dataset.
    InUse,
}

/// Delete the dataset's row unless a queued or running job uses it, in one statement (so no
/// job can be enqueued on it in between).
pub async fn delete_unless_in_use(pool: &AnyPool, id: &str) -> Result<DeleteOutcome, StoreError> {
    let deleted: Option<String> = sqlx::query_scalar(
        "DELETE FROM datasets WHERE id = $1
           AND NOT EXISTS (SELECT 1 FROM jobs WHERE dataset_id = $1 AND status IN ('queued', 'running'))
         RETURNING path",
    )
    .bind(id)
    .fetch_optional(pool)
    .await?;
    Ok(match deleted {
        Some(path) => DeleteOutcome::Deleted { path },
        None if get(pool, id).await?.is_some() => DeleteOutcome::InUse,
        None => DeleteOutcome::NotFound,
    })
}
