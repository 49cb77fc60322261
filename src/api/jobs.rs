//! `/v1/jobs`: submit (validated against the dataset before it is queued), list with filters,
//! show, follow as server-sent events, cancel, and fetch the result.

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::Json;
use futures_util::Stream;
use serde::Serialize;
use serde_json::Value;
use utoipa::ToSchema;

use super::auth::Caller;
use super::body::{parse_id, BodyId, Failure, JsonBody, RequestBody, Seed};
use super::error::{ApiError, ErrorBody};
use super::idempotency;
use super::query::{Limit, Offset, PageQuery, QueryParameters, QueryParams};
use super::AppState;
use crate::auth::Role;
use crate::config::Quota;
use crate::jobs::result::JobResultView;
use crate::jobs::trainer::{DatasetFacts, JobSpec};
use crate::store::datasets::DatasetRow;
use crate::store::idempotency::Answer;
use crate::store::jobs::{CancelOutcome, Enqueued, JobDeleteOutcome, JobFilter, JobRow, NewJob};
use crate::store::{self, StoreError};
use crate::vocabulary::{Algorithm, DatasetKind, ErrorCode, JobStatus};

/// A job's progress.
#[derive(Debug, Serialize, ToSchema)]
pub struct ProgressView {
    pub step: i64,
    pub total: i64,
    /// `step / total` in [0, 1] (1 once succeeded).
    pub fraction: f64,
    pub message: String,
    /// Steps (tabular: iterations) per second over this attempt; null until two reports.
    pub steps_per_second: Option<f64>,
    /// Seconds the job has left: the remaining steps at that rate (tabular BOPAH: at most, as it
    /// may converge before its iteration cap); for a continuous job, the steps at their measured
    /// rate plus AC-BOPAH's hypergradients still due at theirs (before the first, estimated from
    /// its arithmetic), so the warm-up does not promise too little; null while unknown.
    pub eta_seconds: Option<f64>,
}

/// Why a job failed or was canceled.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobErrorView {
    /// `canceled`, `interrupted`, `dataset_missing`, `invalid_dataset`, `invalid_params`, `internal`.
    pub code: String,
    pub message: String,
}

/// A job.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobView {
    pub id: String,
    pub status: JobStatus,
    pub algorithm: Algorithm,
    pub dataset_id: String,
    #[schema(value_type = Object)]
    pub params: Value,
    /// What the job runs: its params validated against the dataset, every default resolved
    /// (`{"tabular": {...}}` or `{"continuous": {...}}`); null for jobs stored before specs
    /// were kept.
    #[schema(value_type = Option<Object>)]
    pub spec: Option<Value>,
    pub seed: u64,
    pub progress: ProgressView,
    pub enqueued_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    pub error: Option<JobErrorView>,
    pub policy_id: Option<String>,
    /// Times a worker started the job.
    pub attempts: i64,
    /// A cancel was requested (the job stops at its next progress check).
    pub cancel_requested: bool,
}

impl JobView {
    pub fn of(row: JobRow) -> JobView {
        let finished = row.is_finished();
        let fraction = if row.status == JobStatus::Succeeded {
            1.0
        } else if row.progress_total > 0 {
            (row.progress_step as f64 / row.progress_total as f64).clamp(0.0, 1.0)
        } else {
            0.0
        };
        JobView {
            error: row.error_code.map(|code| JobErrorView {
                code,
                message: row.error_message.unwrap_or_default(),
            }),
            progress: ProgressView {
                step: row.progress_step,
                total: row.progress_total,
                fraction,
                message: row.progress_message,
                steps_per_second: row.progress_steps_per_second,
                eta_seconds: row.progress_eta_seconds.filter(|_| !finished),
            },
            params: serde_json::from_str(&row.params).unwrap_or(Value::Null),
            spec: row.spec.as_deref().and_then(|s| serde_json::from_str(s).ok()),
            id: row.id,
            status: row.status,
            algorithm: row.algorithm,
            dataset_id: row.dataset_id,
            seed: row.seed as u64,
            enqueued_at: row.enqueued_at,
            started_at: row.started_at,
            finished_at: row.finished_at,
            policy_id: row.policy_id,
            attempts: row.attempts,
            cancel_requested: row.cancel_requested != 0,
        }
    }
}

/// A page of jobs.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobList {
    pub jobs: Vec<JobView>,
    /// Jobs matching the filters in all.
    pub total: i64,
    pub limit: i64,
    pub offset: i64,
}

/// A job submission.
#[derive(Debug, serde::Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"dataset_id": "67e55044-10b1-426f-9247-bb680e5fe0c8", "algorithm": "bopah", "params": {"dof": "per-state"}, "seed": 0}))]
pub struct JobRequest {
    #[schema(value_type = String, format = Uuid)]
    pub dataset_id: BodyId,
    /// Tabular datasets take bopah, basic-rl, ramdp, robust-mdp, spibb and spibb-leq;
    /// continuous ones ac-bopah, ac-bopah-single, klac, bc, vae-bc, bcq and bear.
    pub algorithm: Algorithm,
    /// The algorithm's parameters (docs/api.md lists them); every one has a default. Tabular
    /// bopah: dof (1 | "per-state" | D), profile ("reference" | "paper"), folds,
    /// max_iterations; ramdp: kappa; robust-mdp: delta; spibb / spibb-leq: n_wedge; all tabular:
    /// behaviour_policy ("estimated" | S x A table), gamma (0.95), initial_state,
    /// absorbing_state. Continuous: steps, batch_size, hidden, alpha_init, ... (docs/api.md).
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub params: Option<Value>,
    /// Default 0; at most 2^63 - 1.
    #[serde(default)]
    #[schema(value_type = Option<u64>, maximum = 9223372036854775807_u64)]
    pub seed: Option<Seed>,
}

impl RequestBody for JobRequest {
    fn code_of(field: &str, failure: &Failure) -> ErrorCode {
        match (field, failure) {
            ("algorithm", Failure::UnknownVariant) => ErrorCode::UnknownAlgorithm,
            _ => ErrorCode::InvalidRequest,
        }
    }
}

/// What a job on this dataset is checked against.
fn facts_of(d: &DatasetRow) -> DatasetFacts {
    let dim = |x: Option<i64>| x.unwrap_or(0) as usize;
    DatasetFacts {
        kind: d.kind,
        episodes: d.episodes as usize,
        states: d.states as usize,
        actions: d.actions as usize,
        observation_dim: dim(d.observation_dim),
        action_dim: dim(d.action_dim),
    }
}

fn not_found(id: String) -> ApiError {
    ApiError::NotFound {
        resource: "job",
        id,
        field: Some("id".into()),
    }
}

/// The caller's job `id` (already parsed): a 404 if there is none or it is another tenant's.
async fn job_of(state: &AppState, caller: &Caller, id: &str) -> Result<JobRow, ApiError> {
    let row = store::jobs::get(&state.store.pool, id)
        .await?
        .ok_or_else(|| not_found(id.to_string()))?;
    caller.owns(&row.tenant, || not_found(id.to_string()))?;
    Ok(row)
}

/// Submit a job; it is validated against its dataset, then queued.
#[utoipa::path(post, path = "/v1/jobs", tag = "jobs",
    params(("Idempotency-Key" = Option<String>, Header,
        description = "1 to 255 visible ASCII characters: a retry with the same key and request gets the first answer and queues nothing new")),
    request_body = JobRequest,
    responses(
        (status = 202, description = "Queued", body = JobView),
        (status = 400, description = "Malformed JSON", body = ErrorBody),
        (status = 404, description = "No such dataset", body = ErrorBody),
        (status = 409, description = "The Idempotency-Key was used for another request", body = ErrorBody),
        (status = 415, body = ErrorBody),
        (status = 422, description = "Unknown algorithm or bad params", body = ErrorBody),
        (status = 503, description = "Shutting down", body = ErrorBody),
    ))]
pub async fn submit_job(
    State(state): State<AppState>,
    caller: Caller,
    headers: HeaderMap,
    JsonBody(request): JsonBody<JobRequest>,
) -> Result<Response, ApiError> {
    caller.require(Role::Member, "submitting a job")?;
    let (dataset_id, algorithm) = (request.dataset_id.0, request.algorithm);
    let seed = request.seed.map_or(0, |s| s.0);
    let params = request.params.unwrap_or(Value::Null);
    let canonical_params = params.to_string();
    let key = idempotency::bind(
        idempotency::requested(&headers)?,
        &caller.tenant,
        "POST /v1/jobs",
        &[
            dataset_id.as_bytes(),
            algorithm.as_str().as_bytes(),
            canonical_params.as_bytes(),
            &seed.to_le_bytes(),
        ],
    );
    if let Some(key) = &key {
        if let Some(answer) = idempotency::replay(&state.store.pool, key).await? {
            return Ok(answer);
        }
    }
    let dataset_missing = || ApiError::NotFound {
        resource: "dataset",
        id: dataset_id.clone(),
        field: Some("dataset_id".into()),
    };
    let dataset = store::datasets::get(&state.store.pool, &dataset_id)
        .await?
        .ok_or_else(dataset_missing)?;
    caller.owns(&dataset.tenant, dataset_missing)?;
    let facts = facts_of(&dataset);
    // The dataset passed the limits when it was stored; they may have been lowered since.
    let within = match facts.kind {
        DatasetKind::Continuous => state.limits.check_continuous(facts.observation_dim, facts.action_dim),
        DatasetKind::Tabular => state.limits.check_tabular(Some(facts.states), Some(facts.actions)),
    };
    within.map_err(|e| ApiError::Unprocessable {
        code: super::error::limit_code(e.kind),
        field: Some("dataset_id".into()),
        row: None,
        message: format!("dataset {dataset_id}: {e}"),
    })?;
    let spec = JobSpec::parse(algorithm, &params, facts)?;
    if let JobSpec::Continuous(c) = &spec {
        let max_steps = store::tenant_quotas::effective(&state.store.pool, &caller.tenant, &state.quotas)
            .await?
            .max_steps;
        if c.steps > max_steps {
            return Err(ApiError::OverQuota {
                quota: Quota::Steps,
                message: format!("{} steps is past the quota of {max_steps} steps per job", c.steps),
            });
        }
    }
    let spec = serde_json::to_string(&spec).map_err(|e| ApiError::Internal(e.into()))?;
    if state.queue.is_stopping() {
        return Err(ApiError::ShuttingDown);
    }
    let params = if params.is_null() {
        Value::Object(Default::default())
    } else {
        params
    };
    let id = uuid::Uuid::new_v4().to_string();
    let location = format!("/v1/jobs/{id}");
    let params = params.to_string();
    let job = NewJob {
        id: &id,
        dataset_id: &dataset_id,
        algorithm,
        params: &params,
        seed: seed as i64,
        spec: Some(&spec),
        tenant: &caller.tenant,
    };
    let render = |row: &JobRow| Answer {
        status: StatusCode::ACCEPTED.as_u16(),
        response: serde_json::to_string(&JobView::of(row.clone())).unwrap_or_default(),
        location: Some(location.clone()),
    };
    let keyed = key.as_ref().map(|k| (k, &render as _));
    let row = match store::jobs::insert(&state.store.pool, job, &state.quotas, keyed).await? {
        Enqueued::Queued(row) => *row,
        Enqueued::NoDataset => return Err(dataset_missing()),
        Enqueued::OverQuota(limit) => {
            return Err(ApiError::OverQuota {
                quota: Quota::ActiveJobs,
                message: format!(
                    "tenant {} already has {limit} queued or running jobs, its quota; wait for one to end or cancel it",
                    caller.tenant
                ),
            })
        }
        Enqueued::KeyTaken => {
            let key = key.as_ref().expect("a key was given");
            return idempotency::after_lost_race(&state.store.pool, key).await;
        }
    };
    state.queue.enqueued(&id);
    if let Err(e) = store::jobs::announce(&state.store.pool, state.store.backend).await {
        // The job is stored; other processes' workers find it at their next poll.
        tracing::warn!(error = %e, "could not notify other processes' workers");
    }
    tracing::info!(job_id = %id, %dataset_id, %algorithm, "job queued");
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(JobView::of(row)),
    )
        .into_response())
}

/// The filters and page of a job listing.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct JobsQuery {
    /// Only jobs with this status.
    pub status: Option<JobStatus>,
    /// Only jobs of this algorithm.
    pub algorithm: Option<Algorithm>,
    /// Only jobs on this dataset.
    #[param(value_type = Option<String>, format = Uuid)]
    pub dataset_id: Option<BodyId>,
    /// Page size, 1 to 1000 (default 50).
    #[param(value_type = Option<u64>, minimum = 1, maximum = 1000)]
    pub limit: Option<Limit>,
    /// Jobs to skip (default 0).
    #[param(value_type = Option<u64>)]
    pub offset: Option<Offset>,
}

impl QueryParameters for JobsQuery {
    fn code_of(field: &str, _failure: &Failure) -> ErrorCode {
        match field {
            "dataset_id" => ErrorCode::InvalidId,
            _ => ErrorCode::InvalidQuery,
        }
    }
}

/// List jobs, newest first, filtered and paged.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs",
    params(JobsQuery),
    responses((status = 200, body = JobList), (status = 400, body = ErrorBody)))]
pub async fn list_jobs(
    State(state): State<AppState>,
    caller: Caller,
    QueryParams(q): QueryParams<JobsQuery>,
) -> Result<Json<JobList>, ApiError> {
    let (limit, offset) = PageQuery {
        limit: q.limit,
        offset: q.offset,
    }
    .resolve();
    let filter = JobFilter {
        tenant: caller.tenant,
        status: q.status,
        algorithm: q.algorithm,
        dataset_id: q.dataset_id.map(|d| d.0),
        limit,
        offset,
    };
    let (rows, total) = store::jobs::list(&state.store.pool, &filter).await?;
    Ok(Json(JobList {
        jobs: rows.into_iter().map(JobView::of).collect(),
        total,
        limit: filter.limit,
        offset: filter.offset,
    }))
}

/// A job's status and progress.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "Job id (uuid)")),
    responses((status = 200, body = JobView), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn get_job(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let id = parse_id("id", &id)?;
    Ok(Json(JobView::of(job_of(&state, &caller, &id).await?)))
}

/// Delete a finished job with its result and its policy (row and file). A queued or running
/// job answers 409 `job_not_finished`: cancel it first.
#[utoipa::path(delete, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "Job id (uuid)")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 400, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 409, description = "Queued or running", body = ErrorBody),
    ))]
pub async fn delete_job(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    caller.require(Role::Member, "deleting a job")?;
    let id = parse_id("id", &id)?;
    job_of(&state, &caller, &id).await?;
    match store::jobs::delete_finished(&state.store.pool, &id).await? {
        JobDeleteOutcome::Deleted { policy } => {
            if let Some((policy_id, path)) = policy {
                state.policies.evict(&policy_id);
                let _ = tokio::fs::remove_file(state.store.path_of(&path)).await;
            }
            state.queue.changed(&id);
            Ok(StatusCode::NO_CONTENT)
        }
        JobDeleteOutcome::NotFinished(status) => Err(ApiError::Conflict {
            code: ErrorCode::JobNotFinished,
            message: format!("job {id} is {status}; cancel it before deleting it"),
        }),
        JobDeleteOutcome::NotFound => Err(not_found(id)),
    }
}

/// Cancel a job: a queued one at once (200), a running one at its next progress check (202).
/// A 202 is a promise: the job ends `canceled`, even if it reaches its result before it sees
/// the request (that result is discarded). A job that ended first answers 409 `job_finished`.
#[utoipa::path(post, path = "/v1/jobs/{id}/cancel", tag = "jobs",
    params(("id" = String, Path, description = "Job id (uuid)")),
    responses(
        (status = 200, description = "Canceled", body = JobView),
        (status = 202, description = "Cancel requested: the job stops shortly and ends canceled, whatever it reaches first", body = JobView),
        (status = 404, body = ErrorBody),
        (status = 409, description = "Already finished", body = ErrorBody),
    ))]
pub async fn cancel_job(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<impl IntoResponse, ApiError> {
    caller.require(Role::Member, "canceling a job")?;
    let id = parse_id("id", &id)?;
    job_of(&state, &caller, &id).await?;
    match store::jobs::cancel(&state.store.pool, &id).await? {
        CancelOutcome::Canceled(row) => {
            state.queue.changed(&id);
            Ok((StatusCode::OK, Json(JobView::of(row))))
        }
        CancelOutcome::Requested(row) => {
            state.queue.request_cancel(&id);
            state.queue.changed(&id);
            Ok((StatusCode::ACCEPTED, Json(JobView::of(row))))
        }
        CancelOutcome::Finished(row) => Err(ApiError::Conflict {
            code: ErrorCode::JobFinished,
            message: format!("job {id} has already {}", row.status),
        }),
        CancelOutcome::NotFound => Err(not_found(id)),
    }
}

/// A succeeded job's result: alpha map, validation curve and returns.
#[utoipa::path(get, path = "/v1/jobs/{id}/result", tag = "jobs",
    params(("id" = String, Path, description = "Job id (uuid)")),
    responses(
        (status = 200, body = JobResultView),
        (status = 404, body = ErrorBody),
        (status = 409, description = "The job has not succeeded", body = ErrorBody),
    ))]
pub async fn get_result(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<JobResultView>, ApiError> {
    let id = parse_id("id", &id)?;
    let job = job_of(&state, &caller, &id).await?;
    let text = store::policies::result_of(&state.store.pool, &id).await?;
    match text {
        Some(t) => {
            let mut result: JobResultView = serde_json::from_str(&t).map_err(|e| ApiError::Internal(e.into()))?;
            if let JobResultView::Continuous(r) = &mut result {
                if let Some(alpha) = &mut r.alpha {
                    alpha.download = super::policies::download_url(&r.policy_id);
                }
            }
            Ok(Json(result))
        }
        None => Err(ApiError::Conflict {
            code: ErrorCode::NoResult,
            message: format!("job {id} is {}; only a succeeded job has a result", job.status),
        }),
    }
}

/// A job's state as an event: its `id` is a digest of the state it carries, so a client that
/// reconnects with `Last-Event-ID` is not sent the state it already has.
fn event_of(row: JobRow) -> Event {
    let kind = if row.is_finished() { "status" } else { "progress" };
    match serde_json::to_string(&JobView::of(row)) {
        Ok(data) => Event::default().event(kind).id(event_id(&data)).data(data),
        Err(_) => Event::default().comment("unserialisable"),
    }
}

fn event_id(data: &str) -> String {
    use sha2::{Digest, Sha256};
    store::files::hex(&Sha256::digest(data.as_bytes()))[..16].to_string()
}

/// The id the event of this row carries.
fn event_id_of(row: &JobRow) -> Option<String> {
    serde_json::to_string(&JobView::of(row.clone()))
        .ok()
        .map(|d| event_id(&d))
}

/// Server-sent events: the job's state now, then an event per change (`progress` while queued
/// or running, `status` once finished, which ends the stream; a server shutdown also ends it).
/// Each event is the whole job (a `JobView`) with an `id:`; a reconnect with `Last-Event-ID`
/// skips the state that id names and goes on from there, so nothing is lost: every later
/// state, and the final `status` event, still comes (a stream whose last seen event was the
/// final one ends at once).
#[utoipa::path(get, path = "/v1/jobs/{id}/events", tag = "jobs",
    params(("id" = String, Path, description = "Job id (uuid)"),
        ("Last-Event-ID" = Option<String>, Header, description = "The id of the last event received: a reconnect resumes after it")),
    responses(
        (status = 200, description = "text/event-stream of JobView objects", content_type = "text/event-stream", body = JobView),
        (status = 404, body = ErrorBody),
    ))]
pub async fn job_events(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let id = parse_id("id", &id)?;
    let seen = headers
        .get("last-event-id")
        .and_then(|v| v.to_str().ok())
        .map(|v| v.trim().to_string());
    // Subscribe first so no change between the read and the subscription is missed.
    let changes = state.queue.subscribe();
    let first = job_of(&state, &caller, &id).await?;
    let follow = Follow {
        seen,
        pending: Some(first),
        last: None,
        changes,
        pool: state.store.pool.clone(),
        queue: state.queue.clone(),
        id,
    };
    let stream = futures_util::stream::unfold(follow, |mut f| async move {
        let row = f.next().await?;
        Some((Ok(event_of(row)), f))
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}

/// State of one event stream.
struct Follow {
    /// The client's `Last-Event-ID`.
    seen: Option<String>,
    pending: Option<JobRow>,
    last: Option<JobRow>,
    changes: tokio::sync::broadcast::Receiver<String>,
    pool: sqlx::AnyPool,
    queue: std::sync::Arc<crate::jobs::JobQueue>,
    id: String,
}

impl Follow {
    /// The next different row of the job, or `None` once it has finished (or vanished).
    async fn next(&mut self) -> Option<JobRow> {
        if let Some(row) = self.pending.take() {
            self.last = Some(row.clone());
            let already_seen = self.seen.is_some() && self.seen == event_id_of(&row);
            if !already_seen {
                return Some(row);
            }
        }
        if self.last.as_ref().is_some_and(JobRow::is_finished) {
            return None;
        }
        loop {
            // A shutting-down server ends its streams, or the graceful shutdown would wait for
            // them (clients reconnect and resume from the job's current state).
            if self.queue.is_stopping() {
                return None;
            }
            use tokio::sync::broadcast::error::RecvError;
            match tokio::time::timeout(Duration::from_secs(1), self.changes.recv()).await {
                Ok(Ok(changed)) if changed != self.id => continue,
                Ok(Err(RecvError::Closed)) => tokio::time::sleep(Duration::from_secs(1)).await,
                _ => {}
            }
            let row: Result<Option<JobRow>, StoreError> = store::jobs::get(&self.pool, &self.id).await;
            match row {
                Ok(Some(r)) if Some(&r) != self.last.as_ref() => {
                    self.last = Some(r.clone());
                    return Some(r);
                }
                Ok(Some(_)) => continue,
                _ => return None,
            }
        }
    }
}
