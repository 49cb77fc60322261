//! The one seam between the worker and the two engines. A job request is parsed once into a
//! [`JobSpec`] (the tabular or the continuous engine's validated parameters), against the facts
//! of its dataset; a worker then builds a [`Trainer`] from the spec and the parsed dataset and
//! runs it with the job's seed, a progress callback (that also carries cancellation) and the
//! job's checkpoint file, and stores what it gives back: the policy file, the result and the
//! policy's shape. Which engine a job runs is decided here and only here.

use std::ops::ControlFlow;
use std::path::Path;

use serde_json::Value;

use super::continuous_trainer::ContinuousTrainer;
use super::tabular_trainer::TabularTrainer;
use crate::data::continuous_params::{continuous_job_spec, ContinuousJobSpec};
use crate::data::params::{tabular_job_spec, DatasetShape, ParamError, TabularJobSpec};
use crate::data::policy_file::Provenance;
use crate::data::upload::UploadedDataset;
use crate::vocabulary::{Algorithm, DatasetKind, ErrorCode};

/// What a job's parameters are checked against: its dataset's kind and sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetFacts {
    pub kind: DatasetKind,
    pub episodes: usize,
    /// Tabular: S and A.
    pub states: usize,
    pub actions: usize,
    /// Continuous: the vector sizes.
    pub observation_dim: usize,
    pub action_dim: usize,
}

impl DatasetFacts {
    /// The facts of a parsed dataset.
    pub fn of(dataset: &UploadedDataset) -> DatasetFacts {
        match dataset {
            UploadedDataset::Tabular(d) => DatasetFacts {
                kind: DatasetKind::Tabular,
                episodes: d.episodes.len(),
                states: d.states,
                actions: d.actions,
                observation_dim: 0,
                action_dim: 0,
            },
            UploadedDataset::Continuous(d) => DatasetFacts {
                kind: DatasetKind::Continuous,
                episodes: d.episodes.len(),
                states: 0,
                actions: 0,
                observation_dim: d.observation_dim,
                action_dim: d.action_dim,
            },
        }
    }
}

/// A validated job: the engine's parameters, every default resolved. Its JSON (`{"tabular":
/// {...}}` or `{"continuous": {...}}`) is stored with the job at submission, so that a queued
/// job runs what was accepted even if a later version changes a default.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobSpec {
    Tabular(TabularJobSpec),
    Continuous(ContinuousJobSpec),
}

impl JobSpec {
    /// Validate `algorithm` and `params` (a JSON object, or null) for a dataset with `facts`.
    pub fn parse(algorithm: Algorithm, params: &Value, facts: DatasetFacts) -> Result<JobSpec, ParamError> {
        match facts.kind {
            DatasetKind::Tabular => {
                let shape = DatasetShape {
                    states: facts.states,
                    actions: facts.actions,
                    episodes: facts.episodes,
                };
                tabular_job_spec(algorithm, params, shape).map(JobSpec::Tabular)
            }
            DatasetKind::Continuous => {
                let spec = continuous_job_spec(algorithm, params, facts.episodes)?;
                // Pendulum's observations are [cos, sin, theta-dot] and its action a torque.
                if spec.environment.is_some() && (facts.observation_dim, facts.action_dim) != (3, 1) {
                    return Err(ParamError {
                        field: "environment".into(),
                        message: format!(
                            "Pendulum evaluates policies with 3-dimensional observations and 1-dimensional actions; the dataset has {} and {}",
                            facts.observation_dim, facts.action_dim
                        ),
                        kind: crate::data::params::ParamErrorKind::InvalidParams,
                    });
                }
                Ok(JobSpec::Continuous(spec))
            }
        }
    }
}

/// A progress report: step of total, and a line for people.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainProgress {
    pub step: u64,
    pub total: u64,
    pub message: String,
    /// The engine's own estimate of the seconds left, where it knows better than the step
    /// rate (AC-BOPAH's hypergradients, still to come in its warm-up); `None`: the step rate's.
    pub eta_seconds: Option<f64>,
}

/// Why training ended without a policy.
#[derive(Debug, Clone, PartialEq)]
pub enum TrainError {
    /// The progress callback answered stop (cancel or shutdown).
    Canceled,
    Failed {
        code: ErrorCode,
        message: String,
    },
}

/// What a policy row records of a policy's size: S and A (tabular), or the vector sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PolicyShape {
    pub kind: DatasetKind,
    pub states: i64,
    pub actions: i64,
    pub dims: Option<(i64, i64)>,
}

/// A trained policy as it is stored: the policy file's bytes, the result JSON and the shape.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredPolicy {
    pub file: Vec<u8>,
    pub result_json: String,
    pub shape: PolicyShape,
}

/// Where the policy came from and what the job's result records about the run.
#[derive(Debug, Clone, PartialEq)]
pub struct Origin {
    pub provenance: Provenance,
    pub algorithm: Algorithm,
    /// Wall time of the training.
    pub seconds: f64,
}

/// A finished training, ready to be written once its id is known.
pub trait Trained: Send + Sync {
    /// The policy file, the result and the shape, for a policy with this origin.
    fn stored(&self, origin: &Origin) -> Result<StoredPolicy, serde_json::Error>;
}

/// One engine's run of one job.
pub trait Trainer: Send {
    /// Train with `seed`, reporting every step to `progress` (which answers `Break` to stop),
    /// resuming from and writing checkpoints at `checkpoint` where the engine takes them.
    /// `stopping` answers true once the process is shutting down: an engine that checkpoints
    /// writes one of the step it is at before it ends, so the requeued job loses nothing.
    fn train(
        self: Box<Self>,
        seed: u64,
        progress: &mut dyn FnMut(TrainProgress) -> ControlFlow<()>,
        checkpoint: &Path,
        stopping: &dyn Fn() -> bool,
    ) -> Result<Box<dyn Trained>, TrainError>;
}

/// The trainer of `spec` on `dataset` (`None` when their kinds differ, which a spec parsed
/// against the dataset's facts never does).
pub fn trainer_for(dataset: UploadedDataset, spec: JobSpec) -> Option<Box<dyn Trainer>> {
    match (dataset, spec) {
        (UploadedDataset::Tabular(d), JobSpec::Tabular(s)) => Some(Box::new(TabularTrainer { dataset: d, spec: s })),
        (UploadedDataset::Continuous(d), JobSpec::Continuous(s)) => {
            Some(Box::new(ContinuousTrainer { dataset: d, spec: s }))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// Every algorithm's spec, both profiles included, reads back from its stored JSON as it
    /// was (infinities too: JSON writes them as null).
    #[test]
    fn every_spec_reads_back_from_its_json() {
        let tabular = DatasetFacts {
            kind: DatasetKind::Tabular,
            episodes: 10,
            states: 5,
            actions: 3,
            observation_dim: 0,
            action_dim: 0,
        };
        let continuous = DatasetFacts {
            kind: DatasetKind::Continuous,
            observation_dim: 3,
            action_dim: 1,
            ..tabular
        };
        for algorithm in Algorithm::ALL.iter().copied() {
            let facts = if algorithm.kind() == DatasetKind::Tabular {
                tabular
            } else {
                continuous
            };
            let mut variants = vec![json!({})];
            if matches!(
                algorithm,
                Algorithm::Bopah | Algorithm::AcBopah | Algorithm::AcBopahSingle
            ) {
                variants.push(json!({"profile": "paper"}));
            }
            if algorithm.kind() == DatasetKind::Continuous {
                variants.push(json!({"environment": "pendulum-v1", "max_action": 2.0}));
            }
            for params in variants {
                let spec = JobSpec::parse(algorithm, &params, facts).unwrap();
                let text = serde_json::to_string(&spec).unwrap();
                let back: JobSpec = serde_json::from_str(&text).unwrap();
                assert_eq!(back, spec, "{algorithm} {params}: {text}");
            }
        }
        // A spec checked against the wrong kind of dataset is refused.
        assert!(JobSpec::parse(Algorithm::Klac, &json!({}), tabular).is_err());
        assert!(JobSpec::parse(Algorithm::Bopah, &json!({}), continuous).is_err());
    }
}
