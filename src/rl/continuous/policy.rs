//! A trained continuous policy as it is served: the actor's tanh-Gaussian head (§6.2) with the
//! observation standardisation and action scale it was trained with. `act` answers in
//! environment units: `a = max_action * tanh(u)`, `u ~ N(m(s), exp(ls(s)))`.

use rand::Rng;

use super::mlp::{Mlp, MlpTape};
use super::standard_normal;
use super::tanh_gaussian::{clamp_log_std, log_prob_of};

/// Observation standardisation `(s - mean) / std` (continuous.md: train mean, std + 1e-3).
#[derive(Debug, Clone, PartialEq)]
pub struct Standardiser {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Standardiser {
    /// Mean and (population) std + 1e-3 of `rows` (`n x dim`).
    pub fn fit(rows: &[f32], dim: usize) -> Standardiser {
        let n = (rows.len() / dim).max(1) as f64;
        let mut mean = vec![0.0f64; dim];
        for r in rows.chunks(dim) {
            for (m, &x) in mean.iter_mut().zip(r) {
                *m += f64::from(x) / n;
            }
        }
        let mut var = vec![0.0f64; dim];
        for r in rows.chunks(dim) {
            for ((v, &x), m) in var.iter_mut().zip(r).zip(&mean) {
                *v += (f64::from(x) - m).powi(2) / n;
            }
        }
        Standardiser {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var.iter().map(|&v| (v.sqrt() + 1e-3) as f32).collect(),
        }
    }

    pub fn apply(&self, s: &[f32]) -> Vec<f32> {
        s.iter()
            .zip(&self.mean)
            .zip(&self.std)
            .map(|((x, m), d)| (x - m) / d)
            .collect()
    }

    /// Standardise every row of `rows` in place.
    pub fn apply_rows(&self, rows: &mut [f32]) {
        let dim = self.mean.len();
        for r in rows.chunks_mut(dim) {
            for ((x, m), d) in r.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / d;
            }
        }
    }
}

/// What one query returns per state.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousAction {
    /// In environment units.
    pub action: Vec<f32>,
    /// `log pi(a|s)` of the returned action, in the policy's (-1, 1) units: the tanh-Gaussian
    /// density with its squashing correction.
    pub log_prob: f32,
    /// The pre-tanh Gaussian.
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// A servable policy.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousPolicy {
    pub actor: Mlp,
    pub observations: Standardiser,
    pub max_action: f32,
}

impl ContinuousPolicy {
    pub fn observation_dim(&self) -> usize {
        self.actor.sizes[0]
    }

    pub fn action_dim(&self) -> usize {
        self.actor.sizes[self.actor.sizes.len() - 1] / 2
    }

    /// The pre-tanh Gaussian at a raw observation: (means, log stds).
    pub fn gaussian(&self, observation: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let ad = self.action_dim();
        let out = self
            .actor
            .forward(&self.observations.apply(observation), 1, &mut MlpTape::default())
            .to_vec();
        (
            out[..ad].to_vec(),
            out[ad..].iter().map(|&r| clamp_log_std(r).0).collect(),
        )
    }

    /// The mean action `max_action * tanh(m)` (`sample = false`) or a sample, with its
    /// log-probability and the Gaussian.
    pub fn act(&self, observation: &[f32], sample: bool, rng: &mut impl Rng) -> ContinuousAction {
        let (mean, log_std) = self.gaussian(observation);
        let squashed: Vec<f32> = mean
            .iter()
            .zip(&log_std)
            .map(|(m, ls)| {
                let u = if sample {
                    m + ls.exp() * standard_normal(rng)
                } else {
                    *m
                };
                u.tanh()
            })
            .collect();
        let log_prob = squashed
            .iter()
            .zip(mean.iter().zip(&log_std))
            .map(|(a, (m, ls))| log_prob_of(*m, *ls, *a))
            .sum();
        ContinuousAction {
            action: squashed.iter().map(|a| a * self.max_action).collect(),
            log_prob,
            std: log_std.iter().map(|l| l.exp()).collect(),
            mean,
        }
    }
}
