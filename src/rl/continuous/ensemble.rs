//! Bootstrapped ensembles of critic heads (continuous.md: 5 Q heads per critic): each head is
//! trained on its own multinomial resample of the batch, and value targets use the lower
//! confidence bound `LCB = mean - kappa * std` over heads (kappa = 1), the pessimism that
//! keeps KLAC / AC-BOPAH away from actions the data does not support.

use rand::Rng;

use super::adam::AdamW;
use super::mlp::{Mlp, MlpTape};

/// Multinomial bootstrap counts: for each of `heads` heads, `batch` draws with replacement
/// from the batch; `weights[b * heads + k]` is how often head `k` drew sample `b`.
pub fn bootstrap_weights(batch: usize, heads: usize, rng: &mut impl Rng) -> Vec<f32> {
    let mut w = vec![0.0f32; batch * heads];
    for k in 0..heads {
        for _ in 0..batch {
            w[rng.gen_range(0..batch) * heads + k] += 1.0;
        }
    }
    w
}

/// `mean - kappa * std` over heads (population std) of `values[b * heads + k]`, per sample.
pub fn lower_confidence_bound(values: &[f32], heads: usize, kappa: f32) -> Vec<f32> {
    values
        .chunks(heads)
        .map(|v| {
            let mean = v.iter().sum::<f32>() / heads as f32;
            let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / heads as f32;
            mean - kappa * var.sqrt()
        })
        .collect()
}

/// K scalar-output heads on the same input.
#[derive(Debug, Clone)]
pub struct Ensemble {
    pub heads: Vec<Mlp>,
    opts: Vec<AdamW>,
    tapes: Vec<MlpTape>,
}

impl Ensemble {
    pub fn new(heads: usize, sizes: &[usize], learning_rate: f32, rng: &mut impl Rng) -> Ensemble {
        assert_eq!(sizes.last(), Some(&1), "ensemble heads are scalar");
        let heads: Vec<Mlp> = (0..heads).map(|_| Mlp::new(sizes, rng)).collect();
        Ensemble {
            opts: heads
                .iter()
                .map(|h| {
                    let mut o = AdamW::new(h.params.len(), learning_rate);
                    o.weight_decay = 0.0;
                    o
                })
                .collect(),
            tapes: vec![MlpTape::default(); heads.len()],
            heads,
        }
    }

    pub fn len(&self) -> usize {
        self.heads.len()
    }

    pub fn is_empty(&self) -> bool {
        self.heads.is_empty()
    }

    /// Every head's value, `out[b * K + k]`.
    pub fn predict(&self, x: &[f32], batch: usize) -> Vec<f32> {
        let k_n = self.heads.len();
        let mut out = vec![0.0f32; batch * k_n];
        let mut tape = MlpTape::default();
        for (k, h) in self.heads.iter().enumerate() {
            for (b, v) in h.forward(x, batch, &mut tape).iter().enumerate() {
                out[b * k_n + k] = *v;
            }
        }
        out
    }

    /// Head `k`'s bootstrapped loss `sum_b w_bk (q_k(x_b) - y_b)^2 / sum_b w_bk` and its
    /// gradient (into `grad`).
    pub fn head_loss_gradient(&mut self, k: usize, x: &[f32], y: &[f32], weights: &[f32], grad: &mut Vec<f32>) -> f32 {
        let (k_n, batch) = (self.heads.len(), y.len());
        let total: f32 = (0..batch).map(|b| weights[b * k_n + k]).sum::<f32>().max(1e-12);
        let q = self.heads[k].forward(x, batch, &mut self.tapes[k]);
        let mut loss = 0.0;
        let d_out: Vec<f32> = q
            .iter()
            .zip(y)
            .enumerate()
            .map(|(b, (qv, yv))| {
                let w = weights[b * k_n + k] / total;
                loss += w * (qv - yv) * (qv - yv);
                2.0 * w * (qv - yv)
            })
            .collect();
        grad.resize(self.heads[k].params.len(), 0.0);
        self.heads[k].backward(&mut self.tapes[k], &d_out, grad, false);
        loss
    }

    /// One Adam step of every head on its bootstrap weights; returns the mean head loss.
    pub fn regression_step(&mut self, x: &[f32], y: &[f32], weights: &[f32], grad: &mut Vec<f32>) -> f32 {
        let mut total = 0.0;
        for k in 0..self.heads.len() {
            total += self.head_loss_gradient(k, x, y, weights, grad);
            self.opts[k].update(&mut self.heads[k].params, grad);
        }
        total / self.heads.len() as f32
    }
}
