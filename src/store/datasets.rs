//! The `datasets` table: one row per accepted upload; the file itself lives under `datasets/`.

use sqlx::{Sqlite, SqlitePool, Transaction};

use super::idempotency::{self, Answer, IdempotencyKey};

use super::StoreError;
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

/// Register an uploaded dataset whose file is already in place.
pub async fn insert(pool: &SqlitePool, row: &DatasetRow) -> Result<(), StoreError> {
    let mut tx = pool.begin().await?;
    insert_in(&mut tx, row).await?;
    tx.commit().await?;
    Ok(())
}

/// [`insert`], with the answer recorded under an idempotency key in the same transaction;
/// `false` (nothing written) if the key is already taken.
pub async fn insert_with_key(
    pool: &SqlitePool,
    row: &DatasetRow,
    key: &IdempotencyKey,
    answer: &Answer,
) -> Result<bool, StoreError> {
    let mut tx = pool.begin().await?;
    if !idempotency::record(&mut tx, key, answer).await? {
        return Ok(false);
    }
    insert_in(&mut tx, row).await?;
    tx.commit().await?;
    Ok(true)
}

async fn insert_in(tx: &mut Transaction<'_, Sqlite>, row: &DatasetRow) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO datasets (id, name, kind, format, episodes, transitions, states, actions, bytes, sha256, path, summary, created_at, observation_dim, action_dim, tenant)
         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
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
    .execute(&mut **tx)
    .await?;
    Ok(())
}

pub async fn get(pool: &SqlitePool, id: &str) -> Result<Option<DatasetRow>, StoreError> {
    Ok(sqlx::query_as("SELECT * FROM datasets WHERE id = ?")
        .bind(id)
        .fetch_optional(pool)
        .await?)
}

/// A page of `tenant`'s datasets, newest first.
pub async fn list(pool: &SqlitePool, tenant: &str, limit: i64, offset: i64) -> Result<Vec<DatasetRow>, StoreError> {
    Ok(
        sqlx::query_as("SELECT * FROM datasets WHERE tenant = ?1 ORDER BY created_at DESC, id LIMIT ?2 OFFSET ?3")
            .bind(tenant)
            .bind(limit)
            .bind(offset)
            .fetch_all(pool)
            .await?,
    )
}

/// How many datasets `tenant` has (every tenant's with `None`).
pub async fn count(pool: &SqlitePool, tenant: Option<&str>) -> Result<i64, StoreError> {
    Ok(
        sqlx::query_scalar("SELECT COUNT(*) FROM datasets WHERE ?1 IS NULL OR tenant = ?1")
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
pub async fn delete_unless_in_use(pool: &SqlitePool, id: &str) -> Result<DeleteOutcome, StoreError> {
    let deleted: Option<String> = sqlx::query_scalar(
        "DELETE FROM datasets WHERE id = ?1
           AND NOT EXISTS (SELECT 1 FROM jobs WHERE dataset_id = ?1 AND status IN ('queued', 'running'))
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
