//! Bootstrapped ensembles of critic heads (the authors' code: 5 Q heads per critic): each head is
//! trained on its own multinomial resample of the batch, and value targets use the lower
//! confidence bound `LCB = mean - kappa * std` over heads (kappa = 1), the pessimism that
//! keeps KLAC / AC-BOPAH away from actions the data does not support.

use rand::Rng;

use super::mlp::{Mlp, MlpTape};
use crate::rl::adam::Adam;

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
    vector_lower_confidence_bound(values, heads, 1, kappa)
}

/// [`lower_confidence_bound`] per output of vector-valued heads:
/// `values[(b * heads + k) * outputs + d]` in, `lcb[b * outputs + d]` out.
pub fn vector_lower_confidence_bound(values: &[f32], heads: usize, outputs: usize, kappa: f32) -> Vec<f32> {
    let mut lcb = Vec::with_capacity(values.len() / heads);
    for sample in values.chunks(heads * outputs) {
        for d in 0..outputs {
            let v = |k: usize| sample[k * outputs + d];
            let mean = (0..heads).map(v).sum::<f32>() / heads as f32;
            let var = (0..heads).map(|k| (v(k) - mean) * (v(k) - mean)).sum::<f32>() / heads as f32;
            lcb.push(mean - kappa * var.sqrt());
        }
    }
    lcb
}

/// K heads on the same input, each with `outputs` outputs (1 for a reward critic, `|xi|` for
/// the vector KL critic of eq. 14).
#[derive(Debug, Clone)]
pub struct Ensemble {
    pub heads: Vec<Mlp>,
    pub outputs: usize,
    /// `(coefficient, threshold)` of the gradient penalty on each head's input gradient
    /// (the authors' code: 0.02 and `L sqrt(dim [s, a])`), or none.
    pub gradient_penalty: Option<(f32, f32)>,
    /// The authors' "total loss" for vector heads: each head's loss also takes the squared
    /// error of the outputs' sum ([`Ensemble::head_loss_gradient`]).
    pub total_loss: bool,
    penalty_grad: Vec<f32>,
    pub(crate) opts: Vec<Adam<f32>>,
    tapes: Vec<MlpTape>,
}

impl Ensemble {
    pub fn new(heads: usize, sizes: &[usize], learning_rate: f32, rng: &mut impl Rng) -> Ensemble {
        let outputs = *sizes.last().expect("layer sizes");
        let heads: Vec<Mlp> = (0..heads).map(|_| Mlp::new(sizes, rng)).collect();
        Ensemble {
            opts: heads.iter().map(|h| Adam::new(h.params.len(), learning_rate)).collect(),
            tapes: vec![MlpTape::default(); heads.len()],
            heads,
            outputs,
            gradient_penalty: None,
            total_loss: false,
            penalty_grad: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.heads.len()
    }

    pub fn is_empty(&self) -> bool {
        self.heads.is_empty()
    }

    /// Every head's value, `out[(b * K + k) * outputs + d]`.
    pub fn predict(&self, x: &[f32], batch: usize) -> Vec<f32> {
        let (k_n, d_n) = (self.heads.len(), self.outputs);
        let mut out = vec![0.0f32; batch * k_n * d_n];
        let mut tape = MlpTape::default();
        for (k, h) in self.heads.iter().enumerate() {
            for (b, v) in h.forward(x, batch, &mut tape).chunks(d_n).enumerate() {
                out[(b * k_n + k) * d_n..(b * k_n + k + 1) * d_n].copy_from_slice(v);
            }
        }
        out
    }

    /// Head `k`'s bootstrapped loss `sum_b w_bk ||q_k(x_b) - y_b||^2 / sum_b w_bk` (`y` is
    /// `batch x outputs`) and its gradient (into `grad`). With [`Ensemble::total_loss`] each
    /// sample also adds `(sum_d (q_k(x_b) - y_b)_d)^2`, the squared error of the outputs' sum.
    pub fn head_loss_gradient(&mut self, k: usize, x: &[f32], y: &[f32], weights: &[f32], grad: &mut Vec<f32>) -> f32 {
        let (k_n, d_n) = (self.heads.len(), self.outputs);
        let batch = y.len() / d_n;
        let total: f32 = (0..batch).map(|b| weights[b * k_n + k]).sum::<f32>().max(1e-12);
        let q = self.heads[k].forward(x, batch, &mut self.tapes[k]);
        let mut loss = 0.0;
        let mut d_out: Vec<f32> = q
            .iter()
            .zip(y)
            .enumerate()
            .map(|(i, (qv, yv))| {
                let w = weights[(i / d_n) * k_n + k] / total;
                loss += w * (qv - yv) * (qv - yv);
                2.0 * w * (qv - yv)
            })
            .collect();
        if self.total_loss {
            for (b, (qs, ys)) in q.chunks(d_n).zip(y.chunks(d_n)).enumerate() {
                let w = weights[b * k_n + k] / total;
                let sum: f32 = qs.iter().zip(ys).map(|(a, c)| a - c).sum();
                loss += w * sum * sum;
                for g in &mut d_out[b * d_n..(b + 1) * d_n] {
                    *g += 2.0 * w * sum;
                }
            }
        }
        grad.resize(self.heads[k].params.len(), 0.0);
        self.heads[k].backward(&mut self.tapes[k], &d_out, grad, false);
        loss
    }

    /// One Adam step of every head on its bootstrap weights (plus the gradient penalty, if
    /// set); returns the mean head loss (without the penalty).
    pub fn regression_step(&mut self, x: &[f32], y: &[f32], weights: &[f32], grad: &mut Vec<f32>) -> f32 {
        let mut total = 0.0;
        for k in 0..self.heads.len() {
            total += self.head_loss_gradient(k, x, y, weights, grad);
            if let Some((coefficient, threshold)) = self.gradient_penalty {
                // The loss's forward pass on `x` is still on the tape.
                self.penalty_grad.resize(grad.len(), 0.0);
                let penalised = self.heads[k].gradient_penalty_after_forward(
                    coefficient,
                    threshold,
                    &mut self.tapes[k],
                    &mut self.penalty_grad,
                );
                if penalised.is_some() {
                    for (g, p) in grad.iter_mut().zip(&self.penalty_grad) {
                        *g += p;
                    }
                }
            }
            self.opts[k].descend(&mut self.heads[k].params, grad);
        }
        total / self.heads.len() as f32
    }
}
