//! One worker: claim a job, run it on a blocking thread while relaying its progress to the
//! store, then store the outcome. [`try_execute_job`] does one job (tests drive it directly);
//! [`work`] loops until shutdown.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tracing::Instrument;

use super::continuous::{run_continuous_job, Checkpointing, ContinuousReport};
use super::result::{ContinuousAlphaView, ContinuousJobResult, JobResult};
use super::tabular::{run_tabular_job, TabularReport};
use super::{JobControl, JobQueue, PROGRESS_INTERVAL};
use crate::data::continuous::ContinuousDataset;
use crate::data::continuous_params::continuous_job_spec;
use crate::data::continuous_policy_file::{
    ActorNetwork, AlphaAtStates, ContinuousPolicyFile, LearnedAlphaFile, RankingFile, CONTINUOUS_POLICY_FORMAT,
};
use crate::data::dataset::{Dimensions, TabularDataset};
use crate::data::limits::DatasetLimits;
use crate::data::params::{tabular_job_spec, DatasetShape};
use crate::data::policy_file::{PolicyFile, Provenance, POLICY_FORMAT};
use crate::data::upload::{parse_upload, UploadFormat, UploadedDataset};
use crate::jobs::progress_rate::{Rate, RateEstimate};
use crate::store::jobs::JobRow;
use crate::store::policies::{Finished, PolicyRow};
use crate::store::{self, files, StoreError};
use crate::vocabulary::{Algorithm, DatasetKind, ErrorCode, JobStatus};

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

/// Why a run ended without a policy.
enum RunError {
    Canceled,
    Failed { code: ErrorCode, message: String },
}

/// What a finished run produced.
enum Outcome {
    Tabular(TabularReport),
    Continuous(Box<ContinuousReport>, Option<LearnedAlphaFile>),
}

/// Read and validate the job's dataset file, and run the job.
fn run_blocking(
    path: &Path,
    format: &str,
    dims: Dimensions,
    job: &JobRow,
    control: &JobControl,
    progress: &Mutex<Option<(i64, i64, String)>>,
    checkpoint: &Path,
) -> Result<Outcome, RunError> {
    let fail = |code, message: String| RunError::Failed { code, message };
    let file = std::fs::File::open(path)
        .map_err(|e| fail(ErrorCode::DatasetMissing, format!("cannot open the dataset file: {e}")))?;
    let format = UploadFormat::parse(format).unwrap_or(UploadFormat::Jsonl);
    // The limits were checked when the dataset was stored and again when the job was submitted.
    let dataset = parse_upload(file, format, dims, &DatasetLimits::NONE).map_err(|e| {
        fail(
            ErrorCode::InvalidDataset,
            format!("the stored dataset no longer validates: {e}"),
        )
    })?;
    let params: serde_json::Value =
        serde_json::from_str(&job.params).map_err(|e| fail(ErrorCode::InvalidParams, format!("stored params: {e}")))?;
    let dataset = match dataset {
        UploadedDataset::Tabular(d) => d,
        UploadedDataset::Continuous(d) => return run_continuous(&d, &params, job, control, progress, checkpoint),
    };
    run_tabular(&dataset, &params, job, control, progress).map(Outcome::Tabular)
}

/// `alpha(s)` at the dataset's distinct states, with the features and `xi`.
fn alpha_file(dataset: &ContinuousDataset, report: &ContinuousReport) -> Option<LearnedAlphaFile> {
    let alpha = report.alpha.as_ref()?;
    let mut seen = std::collections::HashSet::new();
    let (mut observations, mut values) = (Vec::new(), Vec::new());
    let standardiser = &report.policy.observations;
    for s in dataset.episodes.iter().flat_map(|e| &e.steps) {
        if seen.insert(s.state.iter().map(|x| x.to_bits()).collect::<Vec<u32>>()) {
            let phi = match &alpha.features {
                Some(f) => f.features(
                    &standardiser
                        .apply(&s.state)
                        .iter()
                        .map(|&x| f64::from(x))
                        .collect::<Vec<_>>(),
                ),
                None => vec![1.0],
            };
            values.push(crate::rl::continuous::alpha::alpha_at(&alpha.xi, &phi));
            observations.push(s.state.clone());
        }
    }
    Some(LearnedAlphaFile {
        parameterisation: if alpha.features.is_some() { "rbf" } else { "global" }.into(),
        xi: alpha.xi.clone(),
        centres: alpha
            .features
            .as_ref()
            .map(|f| f.centres.chunks(f.dim).map(<[f64]>::to_vec).collect())
            .unwrap_or_default(),
        bandwidth: alpha.features.as_ref().map(|f| f.bandwidth),
        at_states: AlphaAtStates {
            observations,
            alpha: values,
        },
    })
}

fn run_continuous(
    dataset: &ContinuousDataset,
    params: &serde_json::Value,
    job: &JobRow,
    control: &JobControl,
    progress: &Mutex<Option<(i64, i64, String)>>,
    checkpoint: &Path,
) -> Result<Outcome, RunError> {
    let spec = continuous_job_spec(job.algorithm, params, dataset.episodes.len()).map_err(|e| RunError::Failed {
        code: ErrorCode::InvalidParams,
        message: e.to_string(),
    })?;
    let mut report = |p: super::continuous::ContinuousProgress| {
        *progress.lock().unwrap() = Some((p.step as i64, p.steps as i64, p.message));
        control.flow(p.step)
    };
    if control.should_stop() {
        return Err(RunError::Canceled);
    }
    let mut sink = |step: u64, bytes: Vec<u8>| match store::files::write_atomically(checkpoint, &bytes) {
        Ok(_) => tracing::debug!(step, "checkpoint written"),
        Err(e) => tracing::warn!(step, error = %e, "could not write a checkpoint"),
    };
    let resume = std::fs::read(checkpoint).ok();
    if resume.is_some() {
        tracing::info!(path = %checkpoint.display(), "resuming from a checkpoint");
    }
    let checkpoints = Checkpointing {
        resume,
        sink: Some(&mut sink),
    };
    let report = run_continuous_job(dataset, &spec, job.seed as u64, &mut report, checkpoints)
        .map_err(|_| RunError::Canceled)?;
    let alpha = alpha_file(dataset, &report);
    Ok(Outcome::Continuous(Box::new(report), alpha))
}

fn run_tabular(
    dataset: &TabularDataset,
    params: &serde_json::Value,
    job: &JobRow,
    control: &JobControl,
    progress: &Mutex<Option<(i64, i64, String)>>,
) -> Result<TabularReport, RunError> {
    let fail = |code, message: String| RunError::Failed { code, message };
    let shape = DatasetShape {
        states: dataset.states,
        actions: dataset.actions,
        episodes: dataset.episodes.len(),
    };
    let spec =
        tabular_job_spec(job.algorithm, params, shape).map_err(|e| fail(ErrorCode::InvalidParams, e.to_string()))?;
    let mut report = |p: crate::rl::tabular::bopah::Progress| {
        *progress.lock().unwrap() = Some((
            p.iteration as i64,
            p.max_iterations as i64,
            format!(
                "iteration {}/{}: validation return {:.6}, mean alpha {:.6}",
                p.iteration, p.max_iterations, p.point.validation_return, p.point.alpha_mean
            ),
        ));
        control.flow(p.iteration as u64)
    };
    if control.should_stop() {
        return Err(RunError::Canceled);
    }
    run_tabular_job(dataset, &spec, job.seed as u64, &mut report).map_err(|_| RunError::Canceled)
}

/// Claim and run the oldest queued job, if any.
pub async fn try_execute_job(queue: &Arc<JobQueue>) -> Result<Executed, StoreError> {
    if queue.is_stopping() {
        return Ok(Executed::EmptyQueue);
    }
    let Some(job) = store::jobs::claim_next(&queue.store.pool).await? else {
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
        store::jobs::finish_unsuccessfully(pool, &job.id, JobStatus::Failed, ErrorCode::DatasetMissing, msg).await?;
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
    let mut tick = tokio::time::interval(PROGRESS_INTERVAL);
    // The last progress written, repeated with the elapsed time when an algorithm reports
    // nothing for a second (the baselines report only at the end), so progress is at least
    // once a second.
    let (mut last, mut last_write) = ((0i64, 0i64, "running".to_string()), Instant::now());
    let (mut rate, mut speed) = (RateEstimate::default(), Rate::default());
    let joined = loop {
        tokio::select! {
            r = &mut task => break r,
            _ = tick.tick() => {
                let latest = progress.lock().unwrap().take();
                if let Some((step, total, message)) = latest {
                    speed = rate.observe(step, total, started.elapsed().as_secs_f64());
                    store::jobs::update_progress(pool, &job.id, step, total, &message, speed).await?;
                    queue.changed(&job.id);
                    (last, last_write) = ((step, total, message), Instant::now());
                } else if last_write.elapsed() >= std::time::Duration::from_secs(1) {
                    let message = format!("{} ({:.0} s)", last.2, started.elapsed().as_secs_f64());
                    store::jobs::update_progress(pool, &job.id, last.0, last.1, &message, speed).await?;
                    queue.changed(&job.id);
                    last_write = Instant::now();
                }
                // A cancel that reached the store before this worker registered the job.
                if store::jobs::cancel_requested(pool, &job.id).await? {
                    control.cancel.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            }
        }
    };
    let seconds = started.elapsed().as_secs_f64();
    // A job interrupted by shutdown keeps its checkpoint to resume from; any other end drops it.
    let interrupted =
        matches!(joined, Ok(Err(RunError::Canceled))) && !control.cancel.load(std::sync::atomic::Ordering::Relaxed);
    let stored = match joined {
        Ok(Ok(outcome)) => store_success(queue, &job, &outcome, seconds).await,
        Ok(Err(RunError::Canceled)) if control.cancel.load(std::sync::atomic::Ordering::Relaxed) => {
            tracing::info!("job canceled");
            let msg = "canceled while running";
            store::jobs::finish_unsuccessfully(pool, &job.id, JobStatus::Canceled, ErrorCode::Canceled, msg).await
        }
        Ok(Err(RunError::Canceled)) => {
            tracing::info!("job interrupted by shutdown; requeued");
            store::jobs::requeue_after_shutdown(pool, &job.id).await
        }
        Ok(Err(RunError::Failed { code, message })) => {
            tracing::warn!(%code, %message, "job failed");
            store::jobs::finish_unsuccessfully(pool, &job.id, JobStatus::Failed, code, &message).await
        }
        Err(panic) => {
            tracing::error!(error = %panic, "job panicked");
            let msg = "the algorithm stopped on an internal error";
            store::jobs::finish_unsuccessfully(pool, &job.id, JobStatus::Failed, ErrorCode::Internal, msg).await
        }
    };
    if !interrupted && stored.is_ok() {
        let _ = std::fs::remove_file(&checkpoint);
    }
    stored
}

/// The policy file's bytes, the result JSON and the policy row's shape.
type Stored = (Vec<u8>, String, PolicyShape);

/// What a policy row records of the policy's size: S and A (tabular), or the vector sizes.
struct PolicyShape {
    kind: DatasetKind,
    states: i64,
    actions: i64,
    dims: Option<(i64, i64)>,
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

fn tabular_files(
    job: &JobRow,
    report: &TabularReport,
    policy_id: &str,
    created_at: &str,
    seconds: f64,
) -> Result<Stored, StoreError> {
    let file = PolicyFile {
        format: POLICY_FORMAT.into(),
        version: 1,
        provenance: provenance(job, policy_id, created_at),
        states: report.states,
        actions: report.actions,
        gamma: report.gamma,
        initial_state: report.initial_state,
        probabilities: report.policy.chunks(report.actions).map(<[f64]>::to_vec).collect(),
        alpha: report.alpha.as_ref().map(|(_, v)| v.clone()),
    };
    let bytes = serde_json::to_vec_pretty(&file).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let result = JobResult::new(&job.id, job.algorithm, policy_id, report, seconds);
    let result_json = serde_json::to_string(&result).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let shape = PolicyShape {
        kind: DatasetKind::Tabular,
        states: report.states as i64,
        actions: report.actions as i64,
        dims: None,
    };
    Ok((bytes, result_json, shape))
}

fn continuous_files(
    job: &JobRow,
    report: &ContinuousReport,
    alpha: &Option<LearnedAlphaFile>,
    policy_id: &str,
    created_at: &str,
    seconds: f64,
) -> Result<Stored, StoreError> {
    let policy = &report.policy;
    let (od, ad) = (policy.observation_dim(), policy.action_dim());
    let file = ContinuousPolicyFile {
        format: CONTINUOUS_POLICY_FORMAT.into(),
        version: 1,
        provenance: provenance(job, policy_id, created_at),
        observation_dim: od,
        action_dim: ad,
        max_action: policy.max_action,
        observation_mean: policy.observations.mean.clone(),
        observation_std: policy.observations.std.clone(),
        actor: ActorNetwork::of(policy),
        alpha: alpha.clone(),
        ranking: policy.ranking.as_ref().map(RankingFile::of),
    };
    let bytes = serde_json::to_vec(&file).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let standardiser = &policy.observations;
    let alpha_view = alpha.as_ref().map(|a| {
        let values = &a.at_states.alpha;
        let fixed = job.algorithm == Algorithm::Klac;
        ContinuousAlphaView {
            parameterisation: if fixed {
                "fixed".into()
            } else {
                a.parameterisation.clone()
            },
            xi: a.xi.clone(),
            centres: a
                .centres
                .iter()
                .map(|c| {
                    c.iter()
                        .zip(standardiser.mean.iter().zip(&standardiser.std))
                        .map(|(x, (m, s))| x * f64::from(*s) + f64::from(*m))
                        .collect()
                })
                .collect(),
            bandwidth: a.bandwidth,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            mean: values.iter().sum::<f64>() / values.len().max(1) as f64,
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            distinct_states: values.len(),
            download: format!("/v1/policies/{policy_id}/download"),
            hypergradient_steps: report.alpha.as_ref().map_or(0, |l| l.hypergradient_steps),
        }
    });
    let result = ContinuousJobResult {
        job_id: job.id.clone(),
        kind: DatasetKind::Continuous,
        algorithm: job.algorithm,
        policy_id: policy_id.into(),
        seconds,
        steps: report.steps,
        train_episodes: report.train_episodes,
        validation_episodes: report.validation_episodes,
        behaviour_validation_return: report.behaviour_validation_return,
        alpha: alpha_view,
        validation_curve: report.validation_curve.clone(),
        evaluations: report.evaluations.clone(),
        resumed_from_step: report.resumed_from,
    };
    let result_json = serde_json::to_string(&result).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let shape = PolicyShape {
        kind: DatasetKind::Continuous,
        states: 0,
        actions: 0,
        dims: Some((od as i64, ad as i64)),
    };
    Ok((bytes, result_json, shape))
}

/// Write the policy file, then the policy row, result row and final status in one transaction.
async fn store_success(queue: &Arc<JobQueue>, job: &JobRow, outcome: &Outcome, seconds: f64) -> Result<(), StoreError> {
    let policy_id = uuid::Uuid::new_v4().to_string();
    let created_at = store::now();
    let (bytes, result_json, shape) = match outcome {
        Outcome::Tabular(r) => tabular_files(job, r, &policy_id, &created_at, seconds)?,
        Outcome::Continuous(r, alpha) => continuous_files(job, r, alpha, &policy_id, &created_at, seconds)?,
    };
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
    };
    match store::policies::finish_succeeded(&queue.store.pool, &row, &result_json).await? {
        Finished::Succeeded => tracing::info!(seconds, kind = %shape.kind, "job succeeded"),
        Finished::Canceled => {
            tracing::info!("job canceled as it finished; its result is discarded");
            let _ = std::fs::remove_file(&path);
        }
        // The job stopped being ours (it cannot, short of a second process on this directory).
        Finished::NotRunning => {
            let _ = std::fs::remove_file(&path);
        }
    }
    Ok(())
}
