//! What AC-BOPAH's validation signal says about the current policy, read once at the end of a
//! run so that a sweep over fixed alphas can ask whether it tracks the true return (the
//! continuous Figure 1; the premise of §4.1 and §6.3).
//!
//! Three readings of the validation return and its slope in alpha:
//! - the valid critic (eq. 16) at the trajectories' first states, `mean_a LCB_kappa
//!   Q_valid(s_0, a)` over policy actions, and eq. 18's hypergradient with the valid critic
//!   reduced by the same `LCB_kappa` (the reward and KL critics keep the trainer's kappa), for
//!   several widths `kappa`: a wider bound is more pessimistic where the valid critic's heads
//!   disagree, which is where the policy has left the validation data;
//! - the weighted (self-normalised) per-decision IS estimate of the validation return, with
//!   unclipped density ratios. Unlike the clipped, unnormalised estimate the trainer reports, it
//!   does not move towards 0 as the policy leaves the data (with Pendulum's negative rewards, 0
//!   is the best return there is), and a constant added to every reward shifts it by that
//!   constant's discounted sum, for any policy;
//! - the effective number of validation trajectories behind that estimate, `(sum w)^2 / sum
//!   w^2` of the full-trajectory weights: how far the policy is from the behaviour, in data.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::ac_bopah::{AcBopah, ValidationTrajectory};
use super::hypergradient::clipped_state_weights;
use crate::rl::off_policy::weighted_per_decision_estimate;

/// The LCB widths of the valid critic a probe reads (the trainer's own is added if missing).
pub const PROBE_KAPPAS: [f32; 4] = [0.0, 1.0, 2.0, 4.0];

/// The valid critic reduced by one LCB width.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidCriticReading {
    pub kappa: f32,
    /// Mean over the validation trajectories' first states of `mean_a LCB_kappa Q_valid(s_0, a)`.
    pub value: f64,
    /// Eq. 18's `d rho_valid / d xi` with this valid-critic reduction, over every trajectory
    /// and state.
    pub hypergradient: Vec<f64>,
}

/// The end-of-run reading of the validation signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationProbe {
    pub readings: Vec<ValidCriticReading>,
    /// The trainer's own LCB width: its reading is the trainer's hypergradient (records kept
    /// before this field existed ran at the default, 1).
    #[serde(default = "default_kappa")]
    pub trainer_kappa: f32,
    /// Weighted per-decision IS estimate of the discounted validation return (unclipped).
    pub weighted_is: f64,
    /// Effective sample size of the full-trajectory importance weights.
    pub effective_trajectories: f64,
    pub trajectories: usize,
}

fn default_kappa() -> f32 {
    1.0
}

impl ValidationProbe {
    /// The reading at LCB width `kappa`, if the probe took it.
    pub fn at(&self, kappa: f32) -> Option<&ValidCriticReading> {
        self.readings.iter().find(|r| r.kappa == kappa)
    }

    /// Eq. 18's `d rho_valid / d xi` as the trainer computes it (at its own LCB width).
    pub fn trainer_hypergradient(&self) -> Option<&[f64]> {
        self.at(self.trainer_kappa).map(|r| r.hypergradient.as_slice())
    }
}

impl AcBopah {
    /// Read the validation signal over every trajectory and state (one draw of policy actions
    /// per state, shared by all widths). The reading at the trainer's own kappa is
    /// [`AcBopah::hypergradient`] with every trajectory and state, draw for draw.
    pub fn validation_probe(&self, trajectories: &[ValidationTrajectory], rng: &mut impl Rng) -> ValidationProbe {
        let mut kappas = PROBE_KAPPAS.to_vec();
        if !kappas.contains(&self.config.lcb_kappa) {
            kappas.push(self.config.lcb_kappa);
        }
        let (h, gamma) = (&self.config.hypergradient, f64::from(self.config.gamma));
        let dims = self.features.len();
        let mut gradients = vec![vec![0.0f64; dims]; kappas.len()];
        let mut values = vec![0.0f64; kappas.len()];
        let mut rewards = Vec::with_capacity(trajectories.len());
        let mut log_ratios = Vec::with_capacity(trajectories.len());
        for t in trajectories {
            let ratios = self.log_ratios(t);
            let weights = clipped_state_weights(&ratios, gamma, h.log_clip, h.weights);
            let states: Vec<usize> = (0..t.rewards.len()).collect();
            let draws = self.critic_draws(t, &states, rng);
            for (k, &kappa) in kappas.iter().enumerate() {
                let q_valid = self.valid.lcb_of(&draws.valid_heads, kappa);
                let first = &q_valid[..draws.actions.min(q_valid.len())];
                values[k] += first.iter().map(|&q| f64::from(q)).sum::<f64>() / first.len().max(1) as f64;
                for (chi, w) in self.chi_from(t, &states, &draws, &q_valid).iter().zip(&weights) {
                    for (g, c) in gradients[k].iter_mut().zip(chi) {
                        *g += w * c;
                    }
                }
            }
            rewards.push(t.rewards.iter().map(|&r| f64::from(r)).collect::<Vec<f64>>());
            log_ratios.push(ratios);
        }
        let n = trajectories.len().max(1) as f64;
        let (weighted_is, effective_trajectories) = weighted_per_decision_estimate(&rewards, &log_ratios, gamma);
        ValidationProbe {
            readings: kappas
                .iter()
                .zip(values)
                .zip(gradients)
                .map(|((&kappa, value), g)| ValidCriticReading {
                    kappa,
                    value: value / n,
                    hypergradient: g.into_iter().map(|x| x / n).collect(),
                })
                .collect(),
            trainer_kappa: self.config.lcb_kappa,
            weighted_is,
            effective_trajectories,
            trajectories: trajectories.len(),
        }
    }
}
