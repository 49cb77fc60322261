//! The behaviour policy `mu(a|s)` that logged the data, with `log mu` computed once: every KL term
//! of eq. 3–5 and every step of the hypergradient (Theorem 5.1) reads it.

use super::kl_policy_iteration::safe_ln;

/// `mu(a|s)` as a flat `S * A` table, with its logarithm (`log 0` floored to stay finite).
#[derive(Debug, Clone, PartialEq)]
pub struct BehaviourPolicy {
    probs: Vec<f64>,
    log_probs: Vec<f64>,
}

impl BehaviourPolicy {
    pub fn new(probs: Vec<f64>) -> Self {
        let log_probs = probs.iter().map(|&p| safe_ln(p)).collect();
        BehaviourPolicy { probs, log_probs }
    }

    pub fn probs(&self) -> &[f64] {
        &self.probs
    }

    pub fn log_probs(&self) -> &[f64] {
        &self.log_probs
    }
}
