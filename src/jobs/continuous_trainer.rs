//! The continuous engine behind the [`Trainer`] seam: [`run_continuous_job_with`] on the dataset
//! and the job's [`JobThreads`], resuming from and writing the job's checkpoint file (also of
//! the step it is at when the server shuts down, so the requeued job loses no step), then the
//! policy file (`bopah.continuous-policy`, with the learned `alpha(s)` at the dataset's distinct
//! states) and the job's result, with its cautions.

use std::ops::ControlFlow;
use std::path::Path;

use super::result::{ContinuousAlphaView, ContinuousJobResult};
use super::threads::JobThreads;
use super::trainer::{Origin, PolicyShape, StoredPolicy, TrainError, TrainProgress, Trained, Trainer};
use crate::data::continuous::ContinuousDataset;
use crate::data::continuous_params::ContinuousJobSpec;
use crate::data::continuous_policy_file::{
    ActorNetwork, AlphaAtStates, ContinuousPolicyFile, LearnedAlphaFile, RankingFile, CONTINUOUS_POLICY_FORMAT,
};
use crate::store::files;
use crate::training::cautions::cautions;
use crate::training::continuous::{run_continuous_job_with, CheckpointProblem, Checkpointing, ContinuousReport};
use crate::vocabulary::{Algorithm, DatasetKind};

/// A continuous job: the dataset and its validated spec.
pub struct ContinuousTrainer {
    pub dataset: ContinuousDataset,
    pub spec: ContinuousJobSpec,
}

/// A finished continuous run and its `alpha(s)` map.
struct ContinuousOutcome {
    report: ContinuousReport,
    alpha: Option<LearnedAlphaFile>,
    /// The job's `lipschitz`, for the result's cautions.
    lipschitz: f64,
}

impl Trainer for ContinuousTrainer {
    fn train(
        self: Box<Self>,
        seed: u64,
        progress: &mut dyn FnMut(TrainProgress) -> ControlFlow<()>,
        checkpoint: &Path,
        stopping: &dyn Fn() -> bool,
    ) -> Result<Box<dyn Trained>, TrainError> {
        let mut report = |p: crate::training::continuous::ContinuousProgress| {
            progress(TrainProgress {
                step: p.step,
                total: p.steps,
                message: p.message,
                eta_seconds: p.eta_seconds,
            })
        };
        let mut sink = |step: u64, bytes: Vec<u8>| match files::write_atomically(checkpoint, &bytes) {
            Ok(_) => tracing::debug!(step, "checkpoint written"),
            Err(e) => tracing::warn!(step, error = %e, "could not write a checkpoint"),
        };
        let resume = std::fs::read(checkpoint).ok();
        if resume.is_some() {
            tracing::info!(path = %checkpoint.display(), "resuming from a checkpoint");
        }
        let mut problems = |p: CheckpointProblem| match p {
            CheckpointProblem::Refused(e) => {
                tracing::warn!(error = %e, "ignoring a checkpoint that does not fit this job; starting over")
            }
            CheckpointProblem::NotWritten { step, error } => {
                tracing::warn!(step, error = %error, "could not write a checkpoint")
            }
        };
        let checkpoints = Checkpointing {
            resume,
            sink: Some(&mut sink),
            problems: Some(&mut problems),
            stop: Some(stopping),
        };
        let threads = JobThreads::new(self.spec.threads);
        let report = run_continuous_job_with(&threads, &self.dataset, &self.spec, seed, &mut report, checkpoints)
            .map_err(|_| TrainError::Canceled)?;
        let alpha = alpha_file(&self.dataset, &report);
        Ok(Box::new(ContinuousOutcome {
            report,
            alpha,
            lipschitz: self.spec.lipschitz,
        }))
    }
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

impl Trained for ContinuousOutcome {
    fn stored(&self, origin: &Origin) -> Result<StoredPolicy, serde_json::Error> {
        let (report, alpha) = (&self.report, &self.alpha);
        let policy = &report.policy;
        let (od, ad) = (policy.observation_dim(), policy.action_dim());
        let policy_id = &origin.provenance.id;
        let file = ContinuousPolicyFile {
            format: CONTINUOUS_POLICY_FORMAT.into(),
            version: 1,
            provenance: origin.provenance.clone(),
            observation_dim: od,
            action_dim: ad,
            max_action: policy.max_action,
            observation_mean: policy.observations.mean.clone(),
            observation_std: policy.observations.std.clone(),
            actor: ActorNetwork::of(policy),
            alpha: alpha.clone(),
            ranking: policy.ranking.as_ref().map(RankingFile::of),
        };
        let standardiser = &policy.observations;
        let alpha_view = alpha.as_ref().map(|a| {
            let values = &a.at_states.alpha;
            let fixed = origin.algorithm == Algorithm::Klac;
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
                download: String::new(),
                hypergradient_steps: report.alpha.as_ref().map_or(0, |l| l.hypergradient_steps),
            }
        });
        let result = ContinuousJobResult {
            job_id: origin.provenance.job_id.clone(),
            kind: DatasetKind::Continuous,
            algorithm: origin.algorithm,
            policy_id: policy_id.clone(),
            seconds: origin.seconds,
            steps: report.steps,
            train_episodes: report.train_episodes,
            validation_episodes: report.validation_episodes,
            behaviour_validation_return: report.behaviour_validation_return,
            alpha: alpha_view,
            validation_curve: report.validation_curve.clone(),
            evaluations: report.evaluations.clone(),
            resumed_from_step: report.resumed_from,
            cautions: cautions(report, self.lipschitz, od + ad),
        };
        Ok(StoredPolicy {
            file: serde_json::to_vec(&file)?,
            result_json: serde_json::to_string(&result)?,
            shape: PolicyShape {
                kind: DatasetKind::Continuous,
                states: 0,
                actions: 0,
                dims: Some((od as i64, ad as i64)),
            },
        })
    }
}
