//! Bootstrapped ensembles of critic heads (the authors' code: 5 Q heads per critic): each head is
//! trained on its own multinomial resample of the batch, and value targets use the lower
//! confidence bound `LCB = mean - kappa * std` over heads (kappa = 1), the pessimism that
//! keeps KLAC / AC-BOPAH away from actions the data does not support.
//!
//! A head may also be made conservative off the data ([`Ensemble::conservative_step_with`]): its
//! loss gains `beta sum_b w_b (q(s_b, a'_b) - q(s_b, a_b)) / sum_b w_b`, which pushes its value
//! down at other actions `a'` (the policy's) and up at the logged ones, the penalty of
//! conservative Q-learning (Kumar et al. 2020, eq. 2, with one sampled action). Not in the
//! paper: it is this project's option for the valid critic ([`super::ac_bopah`]).

use rand::Rng;

use super::mlp::{Mlp, MlpTape};
use crate::rl::adam::Adam;
use crate::rl::fold_map::{FoldMap, Sequential};

/// Where a critic ensemble's bootstrap weights come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Bootstrap {
    /// One multinomial(N, 1/N) count per dataset sample and head, drawn once for the whole
    /// dataset (the authors' code; [`super::transitions::Transitions::with_bootstrap`]).
    #[default]
    PerSample,
    /// A fresh multinomial resample of every minibatch ([`bootstrap_weights`]): this
    /// project's rule before it took the authors', which shrinks the spread between heads.
    PerMinibatch,
}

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
/// the vector KL critic of eq. 14). The heads are independent: [`Ensemble::regression_step_with`]
/// and [`Ensemble::predict_with`] hand them to a [`FoldMap`], and the results do not depend on
/// which map ran them.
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
    pub(crate) opts: Vec<Adam<f32>>,
    /// Per head: its tapes, its loss gradient and its penalty gradient (scratch).
    scratch: Vec<HeadScratch>,
}

#[derive(Debug, Clone, Default)]
struct HeadScratch {
    tape: MlpTape,
    drawn: DrawnRows,
    grad: Vec<f32>,
    penalty_grad: Vec<f32>,
    /// The conservative term's other actions: their drawn rows, those rows' inputs, tape and
    /// gradient.
    off: DrawnRows,
    off_x: Vec<f32>,
    off_grad: Vec<f32>,
}

/// The rows a head's bootstrap drew (weight above 0), their output gradients and their tape:
/// the loss's backward pass runs on these alone ([`HeadLoss::loss_gradient`]).
#[derive(Debug, Clone, Default)]
struct DrawnRows {
    rows: Vec<usize>,
    d_out: Vec<f32>,
    tape: MlpTape,
}

/// What one head's loss needs to know about the ensemble and the batch.
struct HeadLoss<'a> {
    k: usize,
    heads: usize,
    outputs: usize,
    total_loss: bool,
    x: &'a [f32],
    y: &'a [f32],
    weights: &'a [f32],
    /// The conservative term: `[s, a']` rows (as `x`) and `beta`.
    off: Option<(&'a [f32], f32)>,
}

impl HeadLoss<'_> {
    /// Head `k`'s bootstrapped loss and its gradient (into `grad`); see
    /// [`Ensemble::head_loss_gradient`]. A sample the head's bootstrap did not draw (weight 0,
    /// about e^-1 of them) has an output gradient of exactly zero, so the backward pass runs on
    /// the drawn rows alone ([`MlpTape::keep_rows`]): the same gradient bit for bit with about
    /// a third fewer products in it. `tape` keeps the whole batch's forward pass (the gradient
    /// penalty's input).
    ///
    /// With the conservative term its value is returned apart, `(loss, gap)` with `gap =
    /// sum_b w_b (q(x'_b) - q(x_b)) / sum_b w_b`, and `beta` times its gradient is added: `-beta
    /// w_b / sum w` to each drawn row's output gradient, and the backward pass of `+beta w_b /
    /// sum w` at the drawn rows of `x'`.
    fn loss_gradient(&self, head: &Mlp, scratch: &mut HeadScratch) -> (f32, f32) {
        let HeadScratch {
            tape,
            drawn,
            grad,
            off,
            off_x,
            off_grad,
            ..
        } = scratch;
        let (k, k_n, d_n) = (self.k, self.heads, self.outputs);
        let (y, weights) = (self.y, self.weights);
        let batch = y.len() / d_n;
        let total: f32 = (0..batch).map(|b| weights[b * k_n + k]).sum::<f32>().max(1e-12);
        let q = head.forward(self.x, batch, tape);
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
        let mut gap = 0.0;
        if let Some((_, beta)) = self.off {
            for (i, (g, qv)) in d_out.iter_mut().zip(q).enumerate() {
                let w = weights[(i / d_n) * k_n + k] / total;
                gap -= w * qv;
                *g -= beta * w;
            }
        }
        grad.resize(head.params.len(), 0.0);
        drawn.rows.clear();
        drawn.rows.extend((0..batch).filter(|&b| weights[b * k_n + k] != 0.0));
        if drawn.rows.len() == batch {
            head.backward(tape, &d_out, grad, false);
        } else if drawn.rows.is_empty() {
            grad.fill(0.0);
        } else {
            drawn.d_out.clear();
            for &b in &drawn.rows {
                drawn.d_out.extend_from_slice(&d_out[b * d_n..(b + 1) * d_n]);
            }
            tape.keep_rows(&drawn.rows, &mut drawn.tape);
            head.backward(&mut drawn.tape, &drawn.d_out, grad, false);
        }
        if let Some((x_off, beta)) = self.off {
            if !drawn.rows.is_empty() {
                let width = x_off.len() / batch;
                off.rows.clone_from(&drawn.rows);
                off_x.clear();
                for &b in &off.rows {
                    off_x.extend_from_slice(&x_off[b * width..(b + 1) * width]);
                }
                let q_off = head.forward(off_x, off.rows.len(), &mut off.tape);
                off.d_out.clear();
                for (j, &b) in off.rows.iter().enumerate() {
                    let w = weights[b * k_n + k] / total;
                    for qv in &q_off[j * d_n..(j + 1) * d_n] {
                        gap += w * qv;
                        off.d_out.push(beta * w);
                    }
                }
                off_grad.resize(grad.len(), 0.0);
                head.backward(&mut off.tape, &off.d_out, off_grad, false);
                for (g, o) in grad.iter_mut().zip(off_grad.iter()) {
                    *g += o;
                }
            }
        }
        (loss, gap)
    }
}

impl Ensemble {
    pub fn new(heads: usize, sizes: &[usize], learning_rate: f32, rng: &mut impl Rng) -> Ensemble {
        let outputs = *sizes.last().expect("layer sizes");
        let heads: Vec<Mlp> = (0..heads).map(|_| Mlp::new(sizes, rng)).collect();
        Ensemble {
            opts: heads.iter().map(|h| Adam::new(h.params.len(), learning_rate)).collect(),
            scratch: vec![HeadScratch::default(); heads.len()],
            heads,
            outputs,
            gradient_penalty: None,
            total_loss: false,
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
        self.predict_with(&Sequential, x, batch)
    }

    /// [`Ensemble::predict`] with the heads run by `map`.
    pub fn predict_with(&self, map: &impl FoldMap, x: &[f32], batch: usize) -> Vec<f32> {
        let (k_n, d_n) = (self.heads.len(), self.outputs);
        let mut heads: Vec<&Mlp> = self.heads.iter().collect();
        let values = map.map(&mut heads, &|h| h.predict(x, batch));
        let mut out = vec![0.0f32; batch * k_n * d_n];
        for (k, v) in values.iter().enumerate() {
            for (b, v) in v.chunks(d_n).enumerate() {
                out[(b * k_n + k) * d_n..(b * k_n + k + 1) * d_n].copy_from_slice(v);
            }
        }
        out
    }

    /// Head `k`'s bootstrapped loss `sum_b w_bk ||q_k(x_b) - y_b||^2 / sum_b w_bk` (`y` is
    /// `batch x outputs`) and its gradient (into `grad`). With [`Ensemble::total_loss`] each
    /// sample also adds `(sum_d (q_k(x_b) - y_b)_d)^2`, the squared error of the outputs' sum.
    pub fn head_loss_gradient(&mut self, k: usize, x: &[f32], y: &[f32], weights: &[f32], grad: &mut Vec<f32>) -> f32 {
        self.head_objective_gradient(k, self.head_loss(k, x, y, weights, None), grad)
            .0
    }

    /// Head `k`'s conservative objective, its loss plus `beta sum_b w_bk (q_k(x_off_b) -
    /// q_k(x_b)) / sum_b w_bk` (`x_off`: the same states with other actions), and its
    /// gradient (into `grad`).
    #[allow(clippy::too_many_arguments)]
    pub fn head_conservative_objective_gradient(
        &mut self,
        k: usize,
        x: &[f32],
        y: &[f32],
        weights: &[f32],
        x_off: &[f32],
        beta: f32,
        grad: &mut Vec<f32>,
    ) -> f32 {
        let (loss, gap) = self.head_objective_gradient(k, self.head_loss(k, x, y, weights, Some((x_off, beta))), grad);
        loss + beta * gap
    }

    fn head_objective_gradient(&mut self, k: usize, loss: HeadLoss, grad: &mut Vec<f32>) -> (f32, f32) {
        let scratch = &mut self.scratch[k];
        let value = loss.loss_gradient(&self.heads[k], scratch);
        grad.clone_from(&scratch.grad);
        value
    }

    fn head_loss<'a>(
        &self,
        k: usize,
        x: &'a [f32],
        y: &'a [f32],
        weights: &'a [f32],
        off: Option<(&'a [f32], f32)>,
    ) -> HeadLoss<'a> {
        HeadLoss {
            k,
            heads: self.heads.len(),
            outputs: self.outputs,
            total_loss: self.total_loss,
            x,
            y,
            weights,
            off,
        }
    }

    /// One Adam step of every head on its bootstrap weights (plus the gradient penalty, if
    /// set); returns the mean head loss (without the penalty).
    pub fn regression_step(&mut self, x: &[f32], y: &[f32], weights: &[f32]) -> f32 {
        self.regression_step_with(&Sequential, x, y, weights)
    }

    /// [`Ensemble::regression_step`] with the heads run by `map`.
    pub fn regression_step_with(&mut self, map: &impl FoldMap, x: &[f32], y: &[f32], weights: &[f32]) -> f32 {
        self.step_on(map, x, y, weights, None)
    }

    /// [`Ensemble::regression_step_with`] with each head's conservative term at `x_off` (the
    /// batch's states with other actions) and `beta`; returns the mean head loss (without the
    /// penalty and the conservative term).
    pub fn conservative_step_with(
        &mut self,
        map: &impl FoldMap,
        x: &[f32],
        y: &[f32],
        weights: &[f32],
        x_off: &[f32],
        beta: f32,
    ) -> f32 {
        assert_eq!(x_off.len(), x.len(), "x_off: the same states with other actions");
        self.step_on(map, x, y, weights, Some((x_off, beta)))
    }

    fn step_on(
        &mut self,
        map: &impl FoldMap,
        x: &[f32],
        y: &[f32],
        weights: &[f32],
        off: Option<(&[f32], f32)>,
    ) -> f32 {
        let losses: Vec<HeadLoss> = (0..self.heads.len())
            .map(|k| self.head_loss(k, x, y, weights, off))
            .collect();
        let penalty = self.gradient_penalty;
        let mut slots: Vec<_> = self
            .heads
            .iter_mut()
            .zip(&mut self.opts)
            .zip(&mut self.scratch)
            .zip(&losses)
            .collect();
        let per_head = map.map(&mut slots, &|(((head, opt), scratch), loss)| {
            let (value, _) = loss.loss_gradient(head, scratch);
            let HeadScratch {
                tape,
                grad,
                penalty_grad,
                ..
            } = scratch;
            if let Some((coefficient, threshold)) = penalty {
                // The loss's forward pass on `x` is still on the tape.
                penalty_grad.resize(grad.len(), 0.0);
                if head
                    .gradient_penalty_after_forward(coefficient, threshold, tape, penalty_grad)
                    .is_some()
                {
                    for (g, p) in grad.iter_mut().zip(penalty_grad.iter()) {
                        *g += p;
                    }
                }
            }
            opt.descend(&mut head.params, grad);
            value
        });
        per_head.iter().sum::<f32>() / self.heads.len() as f32
    }
}
