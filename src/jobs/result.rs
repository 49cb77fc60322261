//! What a succeeded job reports (`GET /v1/jobs/{id}/result`), built from the engine's report.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::vocabulary::{Algorithm, DatasetKind};

use crate::training::tabular::TabularReport;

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

/// Importance-sampling estimates of the policy's discounted return from the held-out (fold 0
/// validation) episodes, with a bootstrap interval: a model-free check of `validation_return`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct OffPolicyView {
    /// Per-decision importance sampling.
    pub pdis: f64,
    /// Weighted (self-normalised) per-decision importance sampling.
    pub wpdis: f64,
    /// Bootstrap 95% interval and standard error of WPDIS (200 resamples of episodes, seeded
    /// by the job's seed).
    pub wpdis_ci_low: f64,
    pub wpdis_ci_high: f64,
    pub wpdis_std_error: f64,
    /// `(sum w)^2 / sum w^2` of the full-episode weights.
    pub effective_sample_size: f64,
    pub episodes: usize,
    /// `logged` (rows' `behaviour_prob`) or `model` (the behaviour policy the job used).
    pub behaviour: String,
    /// The held-out episodes' mean discounted return: the behaviour policy's own value.
    pub behaviour_return: f64,
}

/// A job's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobResult {
    pub job_id: String,
    pub algorithm: Algorithm,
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
    /// Null when a logged action has probability 0 under the behaviour policy used.
    pub off_policy: Option<OffPolicyView>,
}

impl JobResult {
    pub fn new(job_id: &str, algorithm: Algorithm, policy_id: &str, r: &TabularReport, seconds: f64) -> JobResult {
        JobResult {
            job_id: job_id.into(),
            algorithm,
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
            off_policy: r.off_policy.as_ref().map(|o| OffPolicyView {
                pdis: o.estimate.pdis,
                wpdis: o.estimate.wpdis,
                wpdis_ci_low: o.estimate.wpdis_ci_low,
                wpdis_ci_high: o.estimate.wpdis_ci_high,
                wpdis_std_error: o.estimate.wpdis_std_error,
                effective_sample_size: o.estimate.effective_sample_size,
                episodes: o.estimate.episodes,
                behaviour: o.behaviour.to_string(),
                behaviour_return: o.behaviour_return,
            }),
        }
    }
}

/// A continuous job's learned alpha, summarised (the full map is in the policy file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ContinuousAlphaView {
    /// `rbf` (eq. 13: RBFs at cover-tree centres plus the remainder feature), `global`
    /// (single alpha) or `fixed` (KLAC).
    pub parameterisation: String,
    pub xi: Vec<f64>,
    /// RBF centres in raw observation units (`rbf` only; the remainder feature has none).
    pub centres: Vec<Vec<f64>>,
    /// The RBF bandwidth in standardised units (`rbf` only).
    pub bandwidth: Option<f64>,
    /// `alpha(s)` over the dataset's distinct states.
    pub min: f64,
    pub mean: f64,
    pub max: f64,
    pub distinct_states: usize,
    /// Where `alpha(s)` at every distinct state is: the policy file's `alpha.at_states` (a URL
    /// the API fills in when it serves the result; results are stored without it).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub download: String,
    pub hypergradient_steps: usize,
}

/// A continuous-control job's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ContinuousJobResult {
    pub job_id: String,
    /// Always `continuous`.
    pub kind: DatasetKind,
    pub algorithm: Algorithm,
    pub policy_id: String,
    pub seconds: f64,
    pub steps: u64,
    pub train_episodes: usize,
    pub validation_episodes: usize,
    /// Mean discounted return of the validation trajectories (the behaviour policy's value).
    pub behaviour_validation_return: f64,
    pub alpha: Option<ContinuousAlphaView>,
    /// Every `eval_interval` steps: the valid critic's and the clipped-IS estimates.
    pub validation_curve: Vec<crate::training::continuous::ContinuousCurvePoint>,
    /// True returns in the environment (datasets with `environment` given).
    pub evaluations: Vec<crate::training::continuous::EvaluationPoint>,
    /// The checkpoint step the last attempt resumed from (null: it ran from step 0).
    pub resumed_from_step: Option<u64>,
    /// What the run's own readings say to distrust, each with what to change (empty: none;
    /// absent from results stored before it existed).
    #[serde(default)]
    pub cautions: Vec<crate::training::cautions::Caution>,
}

/// What `GET /v1/jobs/{id}/result` returns: a tabular or a continuous result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum JobResultView {
    Tabular(JobResult),
    Continuous(ContinuousJobResult),
}
