//! The policy file a trained job writes and `GET /v1/policies/{id}/download` returns: one
//! self-describing JSON document with the table `pi(a|s)`, where it came from (job, dataset,
//! algorithm, params, seed) and the model settings it was trained under.

use serde::{Deserialize, Serialize};

use crate::rl::tabular::TabularPolicy;

/// The `format` field of every policy file.
pub const POLICY_FORMAT: &str = "bopah.tabular-policy";

/// Where a policy came from: its id, the job, dataset, algorithm, params and seed that trained
/// it, and when (every policy file carries these at its top level).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Provenance {
    pub id: String,
    pub job_id: String,
    pub dataset_id: String,
    pub algorithm: String,
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
    pub seed: u64,
    pub created_at: String,
}

/// A tabular policy file (version 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PolicyFile {
    /// Always `bopah.tabular-policy`.
    pub format: String,
    pub version: u32,
    #[serde(flatten)]
    pub provenance: Provenance,
    pub states: usize,
    pub actions: usize,
    pub gamma: f64,
    pub initial_state: usize,
    /// `probabilities[s][a] = pi(a|s)`.
    pub probabilities: Vec<Vec<f64>>,
    /// `alpha(s)` per state for BOPAH, null for the baselines.
    pub alpha: Option<Vec<f64>>,
}

impl PolicyFile {
    /// The policy as the engine takes it; `None` if the table's shape disagrees with S x A.
    pub fn policy(&self) -> Option<TabularPolicy> {
        if self.format != POLICY_FORMAT || self.probabilities.len() != self.states {
            return None;
        }
        if self.probabilities.iter().any(|row| row.len() != self.actions) {
            return None;
        }
        TabularPolicy::new(self.states, self.actions, self.probabilities.concat())
    }
}
