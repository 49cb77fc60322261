//! The `jobs` table, which is also the queue: a worker claims the oldest queued job with one
//! `UPDATE ... RETURNING` (SQLite serialises writers; on PostgreSQL the row is picked
//! `FOR UPDATE SKIP LOCKED`, so two workers never get the same job and never wait on each other).
//!
//! A claim is a lease: a fresh `lease_token` and an expiry that the worker renews
//! ([`renew_lease`]) while the job runs. Every later write of the attempt (progress, the final
//! status, the result in [`super::policies::finish_succeeded`]) names the token, so a worker
//! whose lease expired and was taken over writes nothing more: it is fenced.
//!
//! Status moves `queued -> running -> succeeded | failed | canceled`; `running -> queued` only
//! by recovery ([`recover_interrupted`]: at start-up of the embedded store, or once a lease has
//! expired) or a graceful shutdown.

use std::time::Duration;

use sqlx::AnyPool;

use super::idempotency::{self, Answer, IdempotencyKey};
use super::{api_keys, tenant_quotas};
use super::{now, Backend, StoreError};
use crate::config::TenantQuotas;
use crate::vocabulary::{Algorithm, ErrorCode, JobStatus};

/// A job as stored.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct JobRow {
    pub seq: i64,
    pub id: String,
    pub dataset_id: String,
    #[sqlx(try_from = "String")]
    pub algorithm: Algorithm,
    /// JSON.
    pub params: String,
    pub seed: i64,
    pub status: JobStatus,
    pub progress_step: i64,
    pub progress_total: i64,
    pub progress_message: String,
    pub enqueued_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    pub error_code: Option<String>,
    pub error_message: Option<String>,
    pub attempts: i64,
    pub cancel_requested: i64,
    pub policy_id: Option<String>,
    pub progress_steps_per_second: Option<f64>,
    pub progress_eta_seconds: Option<f64>,
    /// The validated spec as JSON (NULL for jobs stored before it was kept).
    pub spec: Option<String>,
    /// The tenant it belongs to (and its dataset and policy).
    pub tenant: String,
    /// The running attempt's claim: its token, its expiry (RFC 3339) and its holder.
    pub lease_token: Option<String>,
    pub lease_expires_at: Option<String>,
    pub worker: Option<String>,
}

impl JobRow {
    pub fn is_finished(&self) -> bool {
        self.status.is_finished()
    }
}

/// A job to enqueue.
#[derive(Debug, Clone, Copy)]
pub struct NewJob<'a> {
    pub id: &'a str,
    pub dataset_id: &'a str,
    pub algorithm: Algorithm,
    pub params: &'a str,
    pub seed: i64,
    pub spec: Option<&'a str>,
    pub tenant: &'a str,
}

/// Makes the answer recorded under an idempotency key from the new row.
pub type RenderAnswer<'a> = dyn Fn(&JobRow) -> Answer + Sync + 'a;

/// What [`insert`] did.
#[derive(Debug)]
pub enum Enqueued {
    Queued(Box<JobRow>),
    /// The dataset does not exist, or is another tenant's (nothing written).
    NoDataset,
    /// The idempotency key is already taken (nothing written).
    KeyTaken,
    /// The tenant already has as many queued and running jobs as its quota, given (nothing
    /// written).
    OverQuota(i64),
}

/// Enqueue a job on an existing dataset of its tenant, atomically with the checks that the
/// dataset exists and that the tenant has fewer queued and running jobs than its quota (its
/// own if it has one, `defaults` otherwise); with a key, the answer `render` makes of the new
/// row is recorded under it in the same transaction.
pub async fn insert(
    pool: &AnyPool,
    job: NewJob<'_>,
    defaults: &TenantQuotas,
    key: Option<(&IdempotencyKey, &RenderAnswer<'_>)>,
) -> Result<Enqueued, StoreError> {
    let mut tx = pool.begin().await?;
    api_keys::lock_tenant_quotas(&mut tx, job.tenant).await?;
    let row: Option<JobRow> = sqlx::query_as(
        "INSERT INTO jobs (id, dataset_id, algorithm, params, seed, status, enqueued_at, spec, tenant)
         SELECT $1, $2, $3, $4, $5, 'queued', $6, $7, $8
         WHERE EXISTS (SELECT 1 FROM datasets WHERE id = $2 AND tenant = $8)
           AND (SELECT COUNT(*) FROM jobs WHERE tenant = $8 AND status IN ('queued', 'running'))
                 < COALESCE((SELECT max_active_jobs FROM tenant_quotas WHERE tenant = $8), $9)
         RETURNING *",
    )
    .bind(job.id)
    .bind(job.dataset_id)
    .bind(job.algorithm.as_str())
    .bind(job.params)
    .bind(job.seed)
    .bind(now())
    .bind(job.spec)
    .bind(job.tenant)
    .bind(defaults.max_active_jobs)
    .fetch_optional(&mut *tx)
    .await?;
    let Some(row) = row else {
        let dataset: Option<i64> = sqlx::query_scalar("SELECT 1 FROM datasets WHERE id = $1 AND tenant = $2")
            .bind(job.dataset_id)
            .bind(job.tenant)
            .fetch_optional(&mut *tx)
            .await?;
        return Ok(if dataset.is_some() {
            // (Read after the insert made this transaction SQLite's writer.)
            let quotas = tenant_quotas::effective_in(&mut tx, job.tenant, defaults).await?;
            Enqueued::OverQuota(quotas.max_active_jobs)
        } else {
            Enqueued::NoDataset
        });
    };
    if let Some((key, render)) = key {
        if !idempotency::record(&mut tx, key, &render(&row)).await? {
            return Ok(Enqueued::KeyTaken);
        }
    }
    tx.commit().await?;
    Ok(Enqueued::Queued(Box::new(row)))
}

pub async fn get(pool: &AnyPool, id: &str) -> Result<Option<JobRow>, StoreError> {
    Ok(sqlx::query_as("SELECT * FROM jobs WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await?)
}

/// Filters of `GET /v1/jobs` (all optional but the tenant) and the page.
#[derive(Debug, Clone, Default)]
pub struct JobFilter {
    pub tenant: String,
    pub status: Option<JobStatus>,
    pub algorithm: Option<Algorithm>,
    pub dataset_id: Option<String>,
    pub limit: i64,
    pub offset: i64,
}

/// A page of jobs, newest first, and how many match in all.
pub async fn list(pool: &AnyPool, f: &JobFilter) -> Result<(Vec<JobRow>, i64), StoreError> {
    const WHERE: &str = "WHERE ($1 IS NULL OR status = $1) AND ($2 IS NULL OR algorithm = $2)
         AND ($3 IS NULL OR dataset_id = $3) AND tenant = $4";
    let rows = sqlx::query_as(&format!(
        "SELECT * FROM jobs {WHERE} ORDER BY seq DESC LIMIT $5 OFFSET $6"
    ))
    .bind(f.status)
    .bind(f.algorithm.map(Algorithm::as_str))
    .bind(&f.dataset_id)
    .bind(&f.tenant)
    .bind(f.limit)
    .bind(f.offset)
    .fetch_all(pool)
    .await?;
    let total = sqlx::query_scalar(&format!("SELECT COUNT(*) FROM jobs {WHERE}"))
        .bind(f.status)
        .bind(f.algorithm.map(Algorithm::as_str))
        .bind(&f.dataset_id)
        .bind(&f.tenant)
        .fetch_one(pool)
        .await?;
    Ok((rows, total))
}

/// Number of jobs per status (every status, zero included).
pub async fn count_by_status(pool: &AnyPool, tenant: Option<&str>) -> Result<Vec<(JobStatus, i64)>, StoreError> {
    let rows: Vec<(JobStatus, i64)> =
        sqlx::query_as("SELECT status, COUNT(*) FROM jobs WHERE $1 IS NULL OR tenant = $1 GROUP BY status")
            .bind(tenant)
            .fetch_all(pool)
            .await?;
    Ok(JobStatus::ALL
        .iter()
        .map(|&s| (s, rows.iter().find(|(k, _)| *k == s).map_or(0, |(_, n)| *n)))
        .collect())
}

/// The PostgreSQL notification channel that tells idle workers of every process that a job
/// may be waiting ([`announce`]).
pub const QUEUE_CHANNEL: &str = "bopah_jobs";

/// On a shared store, wake the idle workers of every process (`NOTIFY bopah_jobs`): a job was
/// enqueued or requeued. The embedded store's workers share the process and its wake-up signal.
pub async fn announce(pool: &AnyPool, backend: Backend) -> Result<(), StoreError> {
    if backend == Backend::Postgres {
        sqlx::query("SELECT pg_notify($1, '')")
            .bind(QUEUE_CHANNEL)
            .execute(pool)
            .await?;
    }
    Ok(())
}

/// The time `after` from now, as stored.
pub fn from_now(after: Duration) -> String {
    let at = chrono::Utc::now() + chrono::Duration::from_std(after).unwrap_or(chrono::Duration::MAX);
    at.to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

/// Claim the oldest queued job for `worker`: mark it running under a fresh lease of `lease`,
/// count the attempt.
pub async fn claim_next(
    pool: &AnyPool,
    backend: Backend,
    worker: &str,
    lease: Duration,
) -> Result<Option<JobRow>, StoreError> {
    let lock = match backend {
        Backend::Sqlite => "",
        Backend::Postgres => "FOR UPDATE SKIP LOCKED",
    };
    Ok(sqlx::query_as(&format!(
        "UPDATE jobs SET status = 'running', started_at = $1, attempts = attempts + 1,
                progress_step = 0, progress_message = 'started',
                progress_steps_per_second = NULL, progress_eta_seconds = NULL,
                lease_token = $2, lease_expires_at = $3, worker = $4
         WHERE seq = (SELECT seq FROM jobs WHERE status = 'queued' AND cancel_requested = 0
                      ORDER BY seq LIMIT 1 {lock})
         RETURNING *"
    ))
    .bind(now())
    .bind(uuid::Uuid::new_v4().to_string())
    .bind(from_now(lease))
    .bind(worker)
    .fetch_optional(pool)
    .await?)
}

/// Extend the lease `token` holds on a running job by `lease` from now. False: the lease is
/// no longer this worker's (it expired and the job was requeued or taken, or the job ended).
pub async fn renew_lease(pool: &AnyPool, id: &str, token: &str, lease: Duration) -> Result<bool, StoreError> {
    let renewed =
        sqlx::query("UPDATE jobs SET lease_expires_at = $3 WHERE id = $1 AND lease_token = $2 AND status = 'running'")
            .bind(id)
            .bind(token)
            .bind(from_now(lease))
            .execute(pool)
            .await?
            .rows_affected();
    Ok(renewed == 1)
}

/// Record progress of a running job, with its speed and expected end when known.
pub async fn update_progress(
    pool: &AnyPool,
    id: &str,
    token: &str,
    step: i64,
    total: i64,
    message: &str,
    rate: crate::jobs::progress_rate::Rate,
) -> Result<bool, StoreError> {
    let updated = sqlx::query(
        "UPDATE jobs SET progress_step = $2, progress_total = $3, progress_message = $4,
                progress_steps_per_second = $5, progress_eta_seconds = $6
         WHERE id = $1 AND status = 'running' AND lease_token = $7",
    )
    .bind(id)
    .bind(step)
    .bind(total)
    .bind(message)
    .bind(rate.steps_per_second)
    .bind(rate.eta_seconds)
    .bind(token)
    .execute(pool)
    .await?
    .rows_affected();
    Ok(updated == 1)
}

/// What a cancel request did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// A queued job, canceled at once.
    Canceled(JobRow),
    /// A running job, flagged; its worker stops at the next progress check.
    Requested(JobRow),
    /// Already succeeded, failed or canceled.
    Finished(JobRow),
    NotFound,
}

pub async fn cancel(pool: &AnyPool, id: &str) -> Result<CancelOutcome, StoreError> {
    let canceled: Option<JobRow> = sqlx::query_as(
        "UPDATE jobs SET status = 'canceled', finished_at = $2, cancel_requested = 1,
                error_code = 'canceled', error_message = 'canceled while queued'
         WHERE id = $1 AND status = 'queued' RETURNING *",
    )
    .bind(id)
    .bind(now())
    .fetch_optional(pool)
    .await?;
    if let Some(row) = canceled {
        return Ok(CancelOutcome::Canceled(row));
    }
    let requested: Option<JobRow> =
        sqlx::query_as("UPDATE jobs SET cancel_requested = 1 WHERE id = $1 AND status = 'running' RETURNING *")
            .bind(id)
            .fetch_optional(pool)
            .await?;
    if let Some(row) = requested {
        return Ok(CancelOutcome::Requested(row));
    }
    Ok(match get(pool, id).await? {
        Some(row) => CancelOutcome::Finished(row),
        None => CancelOutcome::NotFound,
    })
}

/// End a running job as failed or canceled, under its lease `token`. A job whose cancel was
/// requested ends canceled whatever stopped it, as the cancel's 202 answer promised.
pub async fn finish_unsuccessfully(
    pool: &AnyPool,
    id: &str,
    token: &str,
    status: JobStatus,
    code: ErrorCode,
    message: &str,
) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE jobs SET finished_at = $3,
                status = CASE cancel_requested WHEN 1 THEN 'canceled' ELSE $2 END,
                error_code = CASE cancel_requested WHEN 1 THEN 'canceled' ELSE $4 END,
                error_message = CASE cancel_requested WHEN 1 THEN 'canceled while running' ELSE $5 END,
                lease_token = NULL, lease_expires_at = NULL
         WHERE id = $1 AND status = 'running' AND lease_token = $6",
    )
    .bind(id)
    .bind(status)
    .bind(now())
    .bind(code)
    .bind(message)
    .bind(token)
    .execute(pool)
    .await?;
    Ok(())
}

/// Put a running job back in the queue after a graceful shutdown interrupted it; the attempt
/// does not count.
pub async fn requeue_after_shutdown(pool: &AnyPool, id: &str, token: &str) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE jobs SET status = 'queued', started_at = NULL, attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END,
                progress_step = 0, progress_message = 'requeued at shutdown',
                progress_steps_per_second = NULL, progress_eta_seconds = NULL,
                lease_token = NULL, lease_expires_at = NULL, worker = NULL
         WHERE id = $1 AND status = 'running' AND lease_token = $2",
    )
    .bind(id)
    .bind(token)
    .execute(pool)
    .await?;
    Ok(())
}

/// Jobs [`recover_interrupted`] touched.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    pub requeued: Vec<String>,
    pub failed: Vec<String>,
}

/// A job still `running` whose lease expired before `expired_before` (RFC 3339), or any
/// running job when `None` (the embedded store at start-up: the directory lock proves that the
/// process that ran it is gone), belonged to a worker that died or was cut off. It goes back to
/// the queue, or fails with code `interrupted` once it has been started `max_attempts` times. A
/// job whose cancel had been requested is canceled instead. Clearing the lease token fences the
/// old worker, should it come back.
pub async fn recover_interrupted(
    pool: &AnyPool,
    max_attempts: i64,
    expired_before: Option<&str>,
) -> Result<Recovery, StoreError> {
    const STALE: &str = "status = 'running' AND ($1 IS NULL OR lease_expires_at IS NULL OR lease_expires_at < $1)";
    const RELEASE: &str = "lease_token = NULL, lease_expires_at = NULL, worker = NULL";
    let mut tx = pool.begin().await?;
    let t = now();
    sqlx::query(&format!(
        "UPDATE jobs SET status = 'canceled', finished_at = $2, error_code = 'canceled',
                error_message = 'canceled; the process stopped before the job did', {RELEASE}
         WHERE {STALE} AND cancel_requested = 1"
    ))
    .bind(expired_before)
    .bind(&t)
    .execute(&mut *tx)
    .await?;
    let failed: Vec<String> = sqlx::query_scalar(&format!(
        "UPDATE jobs SET status = 'failed', finished_at = $2, error_code = 'interrupted',
                error_message = 'the process stopped during each of ' || attempts || ' attempts', {RELEASE}
         WHERE {STALE} AND attempts >= $3 RETURNING id"
    ))
    .bind(expired_before)
    .bind(&t)
    .bind(max_attempts)
    .fetch_all(&mut *tx)
    .await?;
    let requeued: Vec<String> = sqlx::query_scalar(&format!(
        "UPDATE jobs SET status = 'queued', started_at = NULL, progress_step = 0,
                progress_message = 'requeued after an interrupted attempt',
                progress_steps_per_second = NULL, progress_eta_seconds = NULL, {RELEASE}
         WHERE {STALE} RETURNING id"
    ))
    .bind(expired_before)
    .fetch_all(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(Recovery { requeued, failed })
}

/// Whether a client asked to cancel the job.
pub async fn cancel_requested(pool: &AnyPool, id: &str) -> Result<bool, StoreError> {
    let flag: Option<i64> = sqlx::query_scalar("SELECT cancel_requested FROM jobs WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await?;
    Ok(flag == Some(1))
}

/// What [`delete_finished`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobDeleteOutcome {
    /// The job, its result and its policy rows are gone; `policy` is the policy's id and the
    /// path of its now unreferenced file.
    Deleted {
        policy: Option<(String, String)>,
    },
    /// Queued or running: cancel it first.
    NotFinished(JobStatus),
    NotFound,
}

/// Delete a finished job with its result and policy, in one transaction. A finished job's
/// status never changes again, so the check and the deletes cannot race a worker.
pub async fn delete_finished(pool: &AnyPool, id: &str) -> Result<JobDeleteOutcome, StoreError> {
    let mut tx = pool.begin().await?;
    let status: Option<JobStatus> = sqlx::query_scalar("SELECT status FROM jobs WHERE id = $1")
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
    match status {
        None => return Ok(JobDeleteOutcome::NotFound),
        Some(s) if !s.is_finished() => return Ok(JobDeleteOutcome::NotFinished(s)),
        Some(_) => {}
    }
    let policy: Option<(String, String)> = sqlx::query_as("DELETE FROM policies WHERE job_id = $1 RETURNING id, path")
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
    sqlx::query("DELETE FROM job_results WHERE job_id = $1")
        .bind(id)
        .execute(&mut *tx)
        .await?;
    sqlx::query("DELETE FROM jobs WHERE id = $1")
        .bind(id)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(JobDeleteOutcome::Deleted { policy })
}
