//! The `policies` and `job_results` tables. A job's success is one transaction: the policy row,
//! the result row and the job's final status, so a kill at any point leaves either all three or
//! none (the job is then rerun by recovery).

use sqlx::AnyPool;

use super::{now, StoreError};
use crate::vocabulary::{Algorithm, DatasetKind};

/// A stored policy's metadata; the table itself is in the file at `path`.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct PolicyRow {
    pub id: String,
    pub job_id: String,
    pub dataset_id: String,
    #[sqlx(try_from = "String")]
    pub kind: DatasetKind,
    #[sqlx(try_from = "String")]
    pub algorithm: Algorithm,
    /// Tabular: S and A (0 for continuous policies).
    pub states: i64,
    pub actions: i64,
    pub path: String,
    pub sha256: String,
    pub created_at: String,
    /// Continuous: the sizes of the observation and action vectors (NULL for tabular ones).
    pub observation_dim: Option<i64>,
    pub action_dim: Option<i64>,
    /// The tenant of its job.
    pub tenant: String,
}

/// How [`finish_succeeded`] ended the job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finished {
    /// Succeeded: the policy and result rows are written.
    Succeeded,
    /// A cancel was requested before the result was committed: the job is canceled and the
    /// result discarded, as the cancel's 202 answer promised.
    Canceled,
    /// The job was no longer running under this lease (nothing written): its lease expired
    /// and it was requeued or taken over by another worker.
    NotRunning,
}

/// Mark a running job succeeded with its policy (file already written) and result JSON, unless
/// a cancel was requested first: then it ends canceled. One transaction either way, so a cancel
/// answered 202 (it found the job running and flagged it) always ends `canceled`, and a job
/// that ends `succeeded` answers a later cancel with 409 `job_finished`. Only the holder of
/// the attempt's `lease_token` can commit.
pub async fn finish_succeeded(
    pool: &AnyPool,
    policy: &PolicyRow,
    result: &str,
    lease_token: &str,
) -> Result<Finished, StoreError> {
    let mut tx = pool.begin().await?;
    let updated = sqlx::query(
        "UPDATE jobs SET status = 'succeeded', finished_at = $2, policy_id = $3,
                progress_step = progress_total, progress_message = 'done',
                lease_token = NULL, lease_expires_at = NULL
         WHERE id = $1 AND status = 'running' AND cancel_requested = 0 AND lease_token = $4",
    )
    .bind(&policy.job_id)
    .bind(now())
    .bind(&policy.id)
    .bind(lease_token)
    .execute(&mut *tx)
    .await?
    .rows_affected();
    if updated == 0 {
        let canceled = sqlx::query(
            "UPDATE jobs SET status = 'canceled', finished_at = $2, error_code = 'canceled',
                    error_message = 'canceled while running (the result it reached after the request was discarded)',
                    lease_token = NULL, lease_expires_at = NULL
             WHERE id = $1 AND status = 'running' AND cancel_requested = 1 AND lease_token = $3",
        )
        .bind(&policy.job_id)
        .bind(now())
        .bind(lease_token)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        return Ok(if canceled == 1 {
            Finished::Canceled
        } else {
            Finished::NotRunning
        });
    }
    sqlx::query(
        "INSERT INTO policies (id, job_id, dataset_id, kind, algorithm, states, actions, path, sha256, created_at,
                               observation_dim, action_dim, tenant)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13)",
    )
    .bind(&policy.id)
    .bind(&policy.job_id)
    .bind(&policy.dataset_id)
    .bind(policy.kind.as_str())
    .bind(policy.algorithm.as_str())
    .bind(policy.states)
    .bind(policy.actions)
    .bind(&policy.path)
    .bind(&policy.sha256)
    .bind(&policy.created_at)
    .bind(policy.observation_dim)
    .bind(policy.action_dim)
    .bind(&policy.tenant)
    .execute(&mut *tx)
    .await?;
    sqlx::query("INSERT INTO job_results (job_id, result) VALUES ($1, $2)")
        .bind(&policy.job_id)
        .bind(result)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(Finished::Succeeded)
}

pub async fn get(pool: &AnyPool, id: &str) -> Result<Option<PolicyRow>, StoreError> {
    Ok(sqlx::query_as("SELECT * FROM policies WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await?)
}

/// The result JSON of a succeeded job.
pub async fn result_of(pool: &AnyPool, job_id: &str) -> Result<Option<String>, StoreError> {
    Ok(sqlx::query_scalar("SELECT result FROM job_results WHERE job_id = $1")
        .bind(job_id)
        .fetch_optional(pool)
        .await?)
}

/// A page of `tenant`'s policies, newest first.
pub async fn list(pool: &AnyPool, tenant: &str, limit: i64, offset: i64) -> Result<Vec<PolicyRow>, StoreError> {
    Ok(
        sqlx::query_as("SELECT * FROM policies WHERE tenant = $1 ORDER BY created_at DESC, id LIMIT $2 OFFSET $3")
            .bind(tenant)
            .bind(limit)
            .bind(offset)
            .fetch_all(pool)
            .await?,
    )
}

/// How many policies `tenant` has (every tenant's with `None`).
pub async fn count(pool: &AnyPool, tenant: Option<&str>) -> Result<i64, StoreError> {
    Ok(
        sqlx::query_scalar("SELECT COUNT(*) FROM policies WHERE $1 IS NULL OR tenant = $1")
            .bind(tenant)
            .fetch_one(pool)
            .await?,
    )
}

/// Delete a policy's row; the path of its now unreferenced file, or `None` if there was no
/// such policy. Its job and result stay (the result names a policy that is gone).
pub async fn delete(pool: &AnyPool, id: &str) -> Result<Option<String>, StoreError> {
    Ok(sqlx::query_scalar("DELETE FROM policies WHERE id = $1 RETURNING path")
        .bind(id)
        .fetch_optional(pool)
        .await?)
}
