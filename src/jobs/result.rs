//! What a succeeded job reports (`GET /v1/jobs/{id}/result`), built from the engine's report.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::tabular::TabularReport;

/// The learned `alpha(s)` map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AlphaMap {
    /// `global` (D = 1), `per-state` (D = S) or `tied-D` (`alpha(s) = psi[s mod D]`).
    pub parameterisation: String,
    /// `alpha(s)` for every state.
    pub values: Vec<f64>,
}

/// One point of BOPAH's validation curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ValidationPoint {
    pub iteration: usize,
    /// Mean over folds of the validation model's value of the train-fold policy.
    pub validation_return: f64,
    pub alpha_mean: f64,
}

/// A job's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobResult {
    pub job_id: String,
    pub algorithm: String,
    /// BOPAH's learned map; null for the baselines.
    pub alpha: Option<AlphaMap>,
    /// BOPAH: mean validation value over folds at the final alpha; baselines: the policy's
    /// value on fold 0's validation model.
    pub validation_return: f64,
    pub validation_curve: Vec<ValidationPoint>,
    /// The policy's value on the MLE model of the whole dataset.
    pub train_return: f64,
    /// The behaviour policy's value on fold 0's validation model.
    pub behaviour_validation_return: f64,
    pub policy_id: String,
    /// Wall time of the algorithm.
    pub seconds: f64,
    /// Outer (hypergradient) steps taken; 0 for the baselines.
    pub iterations: usize,
    pub gamma: f64,
    pub initial_state: usize,
}

impl JobResult {
    pub fn new(job_id: &str, algorithm: &str, policy_id: &str, r: &TabularReport, seconds: f64) -> JobResult {
        JobResult {
            job_id: job_id.into(),
            algorithm: algorithm.into(),
            alpha: r.alpha.as_ref().map(|(p, v)| AlphaMap {
                parameterisation: p.clone(),
                values: v.clone(),
            }),
            validation_return: r.validation_return,
            validation_curve: r
                .validation_curve
                .iter()
                .map(|p| ValidationPoint {
                    iteration: p.iteration,
                    validation_return: p.validation_return,
                    alpha_mean: p.alpha_mean,
                })
                .collect(),
            train_return: r.train_return,
            behaviour_validation_return: r.behaviour_validation_return,
            policy_id: policy_id.into(),
            seconds,
            iterations: r.iterations,
            gamma: r.gamma,
            initial_state: r.initial_state,
        }
    }
}
