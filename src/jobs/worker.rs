//! One worker: claim a job, run it on a blocking thread while relaying its progress to the
//! store, then store the outcome. [`try_execute_job`] does one job (tests drive it directly);
//! [`work`] loops until shutdown.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tracing::Instrument;

use super::trainer::{trainer_for, DatasetFacts, JobSpec, Origin, StoredPolicy, TrainError, TrainProgress, Trained};
use super::{JobControl, JobQueue, PROGRESS_INTERVAL};
use crate::data::dataset::Dimensions;
use crate::data::limits::DatasetLimits;
use crate::data::policy_file::Provenance;
use crate::data::upload::{parse_upload, UploadFormat};
use crate::jobs::progress_rate::{Rate, RateEstimate};
use crate::store::jobs::JobRow;
use crate::store::policies::{Finished, PolicyRow};
use crate::store::{self, files, StoreError};
use crate::vocabulary::{DatasetKind, ErrorCode, JobStatus};

/// What one call of [`try_execute_job`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Executed {
    /// Ran the job with this id to an end (succeeded, failed, canceled or requeued).
    Job(String),
    EmptyQueue,
}

/// The worker loop.
pub async fn work(queue: Arc<JobQueue>, index: usize) {
    while !queue.is_stopping() {
        match try_execute_job(&queue).await {
            Ok(Executed::Job(_)) => {}
            Ok(Executed::EmptyQueue) => queue.idle().await,
            Err(e) => {
                tracing::error!(worker = index, error = %e, "worker could not reach the store");
                queue.idle().await;
            }
        }
    }
}

/// The latest progress a job's thread reported: step, total, message and its own estimate of
/// the seconds left.
type Reported = (i64, i64, String, Option<f64>);

/// Read and validate the job's dataset file, parse the job against it, and train.
fn run_blocking(
    path: &Path,
    format: &str,
    dims: Dimensions,
    job: &JobRow,
    control: &JobControl,
    progress: &Mutex<Option<Reported>>,
    checkpoint: &Path,
) -> Result<Box<dyn Trained>, TrainError> {
    let fail = |code, message: String| TrainError::Failed { code, message };
    let file = std::fs::File::open(path)
        .map_err(|e| fail(ErrorCode::DatasetMissing, format!("cannot open the dataset file: {e}")))?;
    let format = format.parse().unwrap_or(UploadFormat::Jsonl);
    // The limits were checked when the dataset was stored and again when the job was submitted.
    let dataset = parse_upload(file, format, dims, &DatasetLimits::NONE).map_err(|e| {
        fail(
            ErrorCode::InvalidDataset,
            format!("the stored dataset no longer validates: {e}"),
        )
    })?;
    // The spec accepted at submission; a job stored before specs were kept is parsed again.
    let spec = match &job.spec {
        Some(text) => serde_json::from_str::<JobSpec>(text)
            .map_err(|e| fail(ErrorCode::InvalidParams, format!("stored spec: {e}")))?,
        None => {
            let params: serde_json::Value = serde_json::from_str(&job.params)
                .map_err(|e| fail(ErrorCode::InvalidParams, format!("stored params: {e}")))?;
            JobSpec::parse(job.algorithm, &params, DatasetFacts::of(&dataset))
                .map_err(|e| fail(ErrorCode::InvalidParams, e.to_string()))?
        }
    };
    let trainer = trainer_for(dataset, spec)
        .ok_or_else(|| fail(ErrorCode::InvalidParams, "the job's kind is not its dataset's".into()))?;
    if control.should_stop() {
        return Err(TrainError::Canceled);
    }
    let mut report = |p: TrainProgress| {
        *progress.lock().unwrap() = Some((p.step as i64, p.total as i64, p.message, p.eta_seconds));
        control.flow(p.step)
    };
    // Shutting down, and the job still this attempt's to keep (neither canceled nor lost to
    // another attempt, which owns the checkpoint then).
    let stopping = || {
        use std::sync::atomic::Ordering::Relaxed;
        control.shutdown.load(Relaxed) && !control.cancel.load(Relaxed) && !control.lost.load(Relaxed)
    };
    trainer.train(job.seed as u64, &mut report, checkpoint, &stopping)
}

/// Claim and run the oldest queued job, if any.
pub async fn try_execute_job(queue: &Arc<JobQueue>) -> Result<Executed, StoreError> {
    if queue.is_stopping() {
        return Ok(Executed::EmptyQueue);
    }
    let Some(job) = store::jobs::claim_next(
        &queue.store.pool,
        queue.store.backend,
        &queue.worker_name(),
        queue.lease,
    )
    .await?
    else {
        return Ok(Executed::EmptyQueue);
    };
    let span = tracing::info_span!("job", job_id = %job.id, dataset_id = %job.dataset_id, algorithm = %job.algorithm);
    let id = job.id.clone();
    let control = queue.register(&id);
    queue.changed(&id);
    let outcome = execute(queue, job, control).instrument(span).await;
    queue.unregister(&id);
    queue.changed(&id);
    outcome.map(|_| Executed::Job(id))
}

async fn execute(queue: &Arc<JobQueue>, job: JobRow, control: Arc<JobControl>) -> Result<(), StoreError> {
    let pool = &queue.store.pool;
    tracing::info!(attempt = job.attempts, "job started");
    let Some(dataset) = store::datasets::get(pool, &job.dataset_id).await? else {
        let msg = "the dataset was deleted before the job ran";
        let token = job.lease_token.as_deref().unwrap_or_default();
        store::jobs::finish_unsuccessfully(pool, &job.id, token, JobStatus::Failed, ErrorCode::DatasetMissing, msg)
            .await?;
        return Ok(());
    };
    let progress = Arc::new(Mutex::new(None));
    let started = Instant::now();
    let checkpoint = queue.store.path_of(&format!("checkpoints/{}.safetensors", job.id));
    let task = {
        let (path, format) = (queue.store.path_of(&dataset.path), dataset.format.clone());
        let tabular = dataset.kind == DatasetKind::Tabular;
        let dims = Dimensions {
            states: tabular.then_some(dataset.states as usize),
            actions: tabular.then_some(dataset.actions as usize),
        };
        let (job, control, progress, checkpoint) = (job.clone(), control.clone(), progress.clone(), checkpoint.clone());
        let span = tracing::Span::current();
        tokio::task::spawn_blocking(move || {
            span.in_scope(|| run_blocking(&path, &format, dims, &job, &control, &progress, &checkpoint))
        })
    };
    tokio::pin!(task);
    let token = job.lease_token.clone().unwrap_or_default();
    let mut tick = tokio::time::interval(PROGRESS_INTERVAL);
    // The last progress written, repeated with the elapsed time when an algorithm reports
    // nothing for a second (the baselines report only at the end), so progress is at least
    // once a second.
    let (mut last, mut last_write) = ((0i64, 0i64, "running".to_string()), Instant::now());
    let (mut rate, mut speed) = (RateEstimate::default(), Rate::default());
    // The lease: renewed every third of it; lost when the store says another attempt holds the
    // job, or when the store could not be reached for a whole lease (it has expired by then).
    let (mut renewed, mut confirmed, mut lost) = (Instant::now(), Instant::now(), false);
    let joined = loop {
        tokio::select! {
            r = &mut task => break r,
            _ = tick.tick() => {
                let relayed = async {
                    let mut held = true;
                    let latest = progress.lock().unwrap().take();
                    if let Some((step, total, message, eta_seconds)) = latest {
                        speed = rate.observe(step, total, started.elapsed().as_secs_f64());
                        speed.eta_seconds = eta_seconds.or(speed.eta_seconds);
                        held &= store::jobs::update_progress(pool, &job.id, &token, step, total, &message, speed).await?;
                        queue.changed(&job.id);
                        (last, last_write) = ((step, total, message), Instant::now());
                    } else if last_write.elapsed() >= std::time::Duration::from_secs(1) {
                        let message = format!("{} ({:.0} s)", last.2, started.elapsed().as_secs_f64());
                        held &= store::jobs::update_progress(pool, &job.id, &token, last.0, last.1, &message, speed).await?;
                        queue.changed(&job.id);
                        last_write = Instant::now();
                    }
                    if renewed.elapsed() >= queue.lease / 3 {
                        held &= store::jobs::renew_lease(pool, &job.id, &token, queue.lease).await?;
                        renewed = Instant::now();
                    }
                    // A cancel that reached the store from another process, or before this
                    // worker registered the job.
                    if store::jobs::cancel_requested(pool, &job.id).await? {
                        control.cancel.store(true, std::sync::atomic::Ordering::Relaxed);
                    }
                    Ok::<bool, StoreError>(held)
                }
                .await;
                match relayed {
                    Ok(true) => confirmed = Instant::now(),
                    Ok(false) => lost = true,
                    Err(e) if confirmed.elapsed() >= queue.lease => {
                        tracing::warn!(error = %e, "the store was out of reach for a whole lease");
                        lost = true;
                    }
                    Err(e) => tracing::warn!(error = %e, "could not reach the store; retrying"),
                }
                if lost && !control.lost.swap(true, std::sync::atomic::Ordering::Relaxed) {
                    tracing::warn!("the job's lease was lost (it expired and the job went back to the queue); stopping without writing");
                }
            }
        }
    };
    if control.lost.load(std::sync::atomic::Ordering::Relaxed) {
        // Another attempt owns the job now (and its checkpoint): write nothing.
        return Ok(());
    }
    let seconds = started.elapsed().as_secs_f64();
    // A job interrupted by shutdown keeps its checkpoint to resume from; any other end drops it.
    let interrupted =
        matches!(joined, Ok(Err(TrainError::Canceled))) && !control.cancel.load(std::sync::atomic::Ordering::Relaxed);
    let stored = match joined {
        Ok(Ok(trained)) => store_success(queue, &job, &token, trained.as_ref(), seconds).await,
        Ok(Err(TrainError::Canceled)) if control.cancel.load(std::sync::atomic::Ordering::Relaxed) => {
            tracing::info!("job canceled");
            let msg = "canceled while running";
            store::jobs::finish_unsuccessfully(pool, &job.id, &token, JobStatus::Canceled, ErrorCode::Canceled, msg)
                .await
        }
        Ok(Err(TrainError::Canceled)) => {
            tracing::info!("job interrupted by shutdown; requeued");
            store::jobs::requeue_after_shutdown(pool, &job.id, &token).await
        }
        Ok(Err(TrainError::Failed { code, message })) => {
            tracing::warn!(%code, %message, "job failed");
            store::jobs::finish_unsuccessfully(pool, &job.id, &token, JobStatus::Failed, code, &message).await
        }
        Err(panic) => {
            tracing::error!(error = %panic, "job panicked");
            let msg = "the algorithm stopped on an internal error";
            store::jobs::finish_unsuccessfully(pool, &job.id, &token, JobStatus::Failed, ErrorCode::Internal, msg).await
        }
    };
    if !interrupted && stored.is_ok() {
        let _ = std::fs::remove_file(&checkpoint);
    }
    stored
}

fn provenance(job: &JobRow, policy_id: &str, created_at: &str) -> Provenance {
    Provenance {
        id: policy_id.into(),
        job_id: job.id.clone(),
        dataset_id: job.dataset_id.clone(),
        algorithm: job.algorithm.to_string(),
        params: serde_json::from_str(&job.params).unwrap_or(serde_json::Value::Null),
        seed: job.seed as u64,
        created_at: created_at.into(),
    }
}

/// Write the policy file, then the policy row, result row and final status in one transaction.
async fn store_success(
    queue: &Arc<JobQueue>,
    job: &JobRow,
    lease_token: &str,
    trained: &dyn Trained,
    seconds: f64,
) -> Result<(), StoreError> {
    let policy_id = uuid::Uuid::new_v4().to_string();
    let created_at = store::now();
    let origin = Origin {
        provenance: provenance(job, &policy_id, &created_at),
        algorithm: job.algorithm,
        seconds,
    };
    let StoredPolicy {
        file: bytes,
        result_json,
        shape,
    } = trained
        .stored(&origin)
        .map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let relative = format!("policies/{policy_id}.json");
    let path = queue.store.path_of(&relative);
    let sha256 = {
        let path = path.clone();
        tokio::task::spawn_blocking(move || files::write_atomically(&path, &bytes))
            .await
            .map_err(|e| StoreError::Corrupt(e.to_string()))??
    };
    let row = PolicyRow {
        id: policy_id,
        job_id: job.id.clone(),
        dataset_id: job.dataset_id.clone(),
        kind: shape.kind,
        algorithm: job.algorithm,
        states: shape.states,
        actions: shape.actions,
        path: relative,
        sha256,
        created_at,
        observation_dim: shape.dims.map(|d| d.0),
        action_dim: shape.dims.map(|d| d.1),
        tenant: job.tenant.clone(),
    };
    let finished = store::policies::finish_succeeded(&queue.store.pool, &row, &result_json, lease_token).await;
    if !matches!(finished, Ok(Finished::Succeeded)) {
        // No committed row names the file: the job was canceled or lost its lease, or the
        // commit failed (the store out of reach, or the server ended a session left idle in its
        // transaction).
        let _ = std::fs::remove_file(&path);
    }
    match finished? {
        Finished::Succeeded => tracing::info!(seconds, kind = %shape.kind, "job succeeded"),
        Finished::Canceled => tracing::info!("job canceled as it finished; its result is discarded"),
        // The lease expired while the result was being stored: the job's next attempt ends it.
        Finished::NotRunning => {
            tracing::warn!("the job's lease was lost before its result was committed; the result is discarded")
        }
    }
    Ok(())
}
