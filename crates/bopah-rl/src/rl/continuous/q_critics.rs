//! The Q critics of the BCQ and BEAR-QL baselines (the authors' code): K heads on `[s, a]` with
//! Polyak targets, regressed (each on its own bootstrap weights, or all on the whole batch) to
//! the soft clipped double-Q target over N candidate next actions,
//!
//! `y = r + gamma (1 - d) max_{j<N} [lambda min_k Q'_k(s', a_j) + (1 - lambda) max_k Q'_k(s', a_j)]`
//!
//! (Fujimoto et al. 2019, eq. 13; Kumar et al. 2019 use the same target), with lambda = 0.75.
//! Both baselines also act by ranking N candidate actions with the first head.

use rand::Rng;

use super::ensemble::Ensemble;
use super::mlp::{polyak, Mlp, MlpTape};

/// The weight of the minimum in the soft clipped double-Q target.
pub const CLIPPED_DOUBLE_Q_LAMBDA: f32 = 0.75;

/// What BCQ and BEAR-QL share: the networks' widths, the optimiser, the batch, and the Q heads
/// with their candidates.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstrainedBaselineConfig {
    /// Hidden width of the critics and of the actor (BEAR) or perturbation network (BCQ).
    pub hidden: usize,
    /// Hidden width of the VAE (750 in BCQ and BEAR).
    pub vae_hidden: usize,
    pub gamma: f32,
    /// Polyak rate of every target network.
    pub tau: f32,
    /// Adam, every network.
    pub learning_rate: f32,
    pub batch: usize,
    /// Q heads (2).
    pub heads: usize,
    /// Candidate actions per state, in the target and when acting.
    pub candidates: usize,
}

impl Default for ConstrainedBaselineConfig {
    fn default() -> Self {
        ConstrainedBaselineConfig {
            hidden: 100,
            vae_hidden: 750,
            gamma: 0.99,
            tau: 0.005,
            learning_rate: 3e-4,
            batch: 64,
            heads: 2,
            candidates: 10,
        }
    }
}

/// Q heads and their targets.
#[derive(Debug, Clone)]
pub struct QCritics {
    pub q: Ensemble,
    pub targets: Vec<Mlp>,
}

impl QCritics {
    /// `heads` heads of sizes `[od + ad, hidden, hidden, 1]`.
    pub fn new(heads: usize, od: usize, ad: usize, hidden: usize, learning_rate: f32, rng: &mut impl Rng) -> Self {
        let q = Ensemble::new(heads, &[od + ad, hidden, hidden, 1], learning_rate, rng);
        QCritics {
            targets: q.heads.clone(),
            q,
        }
    }

    /// `lambda min_k + (1 - lambda) max_k` of the target heads at each `[s, a]` row.
    pub fn soft_clipped_target(&self, sa: &[f32], rows: usize, lambda: f32) -> Vec<f32> {
        let mut lo = vec![f32::INFINITY; rows];
        let mut hi = vec![f32::NEG_INFINITY; rows];
        let mut tape = MlpTape::default();
        for head in &self.targets {
            for (i, v) in head.forward(sa, rows, &mut tape).iter().enumerate() {
                lo[i] = lo[i].min(*v);
                hi[i] = hi[i].max(*v);
            }
        }
        lo.iter()
            .zip(&hi)
            .map(|(l, h)| lambda * l + (1.0 - lambda) * h)
            .collect()
    }

    /// Move every target towards its head.
    pub fn polyak(&mut self, tau: f32) {
        for (t, h) in self.targets.iter_mut().zip(&self.q.heads) {
            polyak(t, h, tau);
        }
    }
}

/// The largest of each group of `candidates` consecutive values.
pub fn max_over_candidates(values: &[f32], candidates: usize) -> Vec<f32> {
    values
        .chunks(candidates)
        .map(|c| c.iter().copied().fold(f32::NEG_INFINITY, f32::max))
        .collect()
}

/// The index of the largest of each group of `candidates` consecutive values.
pub fn argmax_over_candidates(values: &[f32], candidates: usize) -> Vec<usize> {
    values
        .chunks(candidates)
        .map(|c| (0..c.len()).fold(0, |best, j| if c[j] > c[best] { j } else { best }))
        .collect()
}

/// One head's values at `[s, a]` rows and their gradients with respect to the action part.
pub fn head_action_gradient(head: &Mlp, sa: &[f32], rows: usize, od: usize, ad: usize) -> (Vec<f32>, Vec<f32>) {
    let mut tape = MlpTape::default();
    let values = head.forward(sa, rows, &mut tape).to_vec();
    head.input_gradient(&mut tape, &vec![1.0; rows]);
    let grad_a = (0..rows)
        .flat_map(|b| tape.input_grad[b * (od + ad) + od..(b + 1) * (od + ad)].to_vec())
        .collect();
    (values, grad_a)
}
