//! A multilayer perceptron (ReLU hidden layers, linear output) with explicit forward and
//! backward passes over preallocated buffers: no allocation and no autograd graph per step.
//! Parameters live in one flat `f32` vector (per layer: `W` as `in x out` row-major, then
//! `b`), so one optimiser update covers the whole network and checkpoints are one array.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::matmul::matmul;

/// Layer sizes and parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    /// `[in, hidden..., out]`.
    pub sizes: Vec<usize>,
    pub params: Vec<f32>,
}

/// The most rows [`Mlp::predict`] runs at once. Measured (`bench klac-step`'s hypergradient, a
/// 458-wide KL head on 4,000 rows): pieces of 512-1,024 rows run at about 84 GFLOP/s, the
/// whole batch at once at about 62, its activations (7 MB a layer) out of cache.
pub const PREDICT_PIECE: usize = 1024;

/// `(first row, rows)` of each piece [`Mlp::predict`] splits `batch` rows into: one piece up to
/// [`PREDICT_PIECE`] rows, else the fewest pieces of at most that many, equal to within a row.
/// Every piece of a split batch has at least `PREDICT_PIECE / 2` rows, which keeps each
/// product on the path the whole batch's product takes: the `gemm` crate sends small products
/// (`rows * outputs <= 256`, or `rows <= 64` with `outputs <= 64`) to kernels that block or sum
/// the inner dimension in another order, and a split batch's pieces stay above those sizes as
/// the whole batch is. On one path a row's result does not depend on the other rows (the inner
/// dimension's blocks depend on its own length only), so the pieces give the whole batch's bits
/// (tested against [`Mlp::forward`]).
pub fn predict_pieces(batch: usize) -> impl Iterator<Item = (usize, usize)> {
    let pieces = batch.div_ceil(PREDICT_PIECE).max(1);
    let (base, extra) = (batch / pieces, batch % pieces);
    (0..pieces).scan(0, move |start, p| {
        let rows = base + usize::from(p < extra);
        let piece = (*start, rows);
        *start += rows;
        Some(piece)
    })
}

/// Activations and deltas of one forward/backward pass, reused across steps.
#[derive(Debug, Clone, Default)]
pub struct MlpTape {
    batch: usize,
    /// `activations[0]` is the input; `activations[l + 1]` the output of layer `l`.
    activations: Vec<Vec<f32>>,
    delta: Vec<Vec<f32>>,
    /// d loss / d input after [`Mlp::backward`] (if asked for).
    pub input_grad: Vec<f32>,
}

impl MlpTape {
    /// The rows `rows` (in that order) of this tape's forward pass, as the tape of a forward
    /// pass on those rows alone (its activations copied into `into`; the deltas are sized by
    /// the next backward pass). A row's activations do not depend on the other rows, so
    /// [`Mlp::backward`] on `into` is the full tape's backward with the other rows' output
    /// gradients zero: bit for bit, as `tests/continuous_mlp.rs` checks, since a row whose
    /// output gradient is zero adds exactly zero to every parameter gradient.
    pub fn keep_rows(&self, rows: &[usize], into: &mut MlpTape) {
        let batch = self.batch.max(1);
        into.batch = rows.len();
        into.activations.resize(self.activations.len(), Vec::new());
        for (kept, all) in into.activations.iter_mut().zip(&self.activations) {
            let width = all.len() / batch;
            kept.clear();
            for &r in rows {
                kept.extend_from_slice(&all[r * width..(r + 1) * width]);
            }
        }
    }
}

impl Mlp {
    /// Weights `N(0, 1 / fan_in)`, biases 0 (the peer benchmark's initialisation).
    pub fn new(sizes: &[usize], rng: &mut impl Rng) -> Mlp {
        assert!(
            sizes.len() >= 2 && sizes.iter().all(|s| *s > 0),
            "an MLP needs at least two positive sizes"
        );
        let mut params = Vec::new();
        for w in sizes.windows(2) {
            let scale = (1.0 / w[0] as f64).sqrt();
            for _ in 0..w[0] * w[1] {
                let z: f64 = StandardNormal.sample(rng);
                params.push((z * scale) as f32);
            }
            params.extend(std::iter::repeat_n(0.0f32, w[1]));
        }
        Mlp {
            sizes: sizes.to_vec(),
            params,
        }
    }

    pub fn layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// `(offset of W, offset of b)` of layer `l`.
    fn offsets(&self, l: usize) -> (usize, usize) {
        let mut off = 0;
        for w in self.sizes.windows(2).take(l) {
            off += w[0] * w[1] + w[1];
        }
        (off, off + self.sizes[l] * self.sizes[l + 1])
    }

    /// The floating-point operations of [`Mlp::forward`] on `rows` inputs, as
    /// [`super::matmul::flops`] counts them (`2 m k n` a product).
    pub fn forward_flops(&self, rows: usize) -> u64 {
        self.sizes.windows(2).map(|w| 2 * (rows * w[0] * w[1]) as u64).sum()
    }

    /// Outputs (`batch x out`, row-major) for inputs `x` (`batch x in`); keeps what backward needs.
    pub fn forward<'t>(&self, x: &[f32], batch: usize, tape: &'t mut MlpTape) -> &'t [f32] {
        assert_eq!(x.len(), batch * self.sizes[0], "input shape");
        let layers = self.layers();
        // Each layer's output starts as its bias rows, written over whatever the tape held (no
        // zeroing first); the deltas are sized by the first backward pass that needs them.
        if tape.batch != batch || tape.activations.len() != layers + 1 {
            tape.batch = batch;
            tape.activations = vec![Vec::new(); layers + 1];
            tape.delta.clear();
        }
        tape.activations[0].clear();
        tape.activations[0].extend_from_slice(x);
        for l in 0..layers {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.offsets(l);
            let (before, after) = tape.activations.split_at_mut(l + 1);
            let (input, out) = (&before[l], &mut after[0]);
            out.clear();
            // One allocation for a fresh tape, not a doubling per few rows.
            out.reserve(batch * fan_out);
            for _ in 0..batch {
                out.extend_from_slice(&self.params[b..b + fan_out]);
            }
            matmul(
                out,
                input,
                false,
                &self.params[w..b],
                false,
                batch,
                fan_in,
                fan_out,
                true,
            );
            if l + 1 < layers {
                for v in out.iter_mut() {
                    *v = v.max(0.0);
                }
            }
        }
        &tape.activations[layers]
    }

    /// Outputs (`batch x out`) for inputs `x`, with no tape kept: [`Mlp::forward`] bit for bit,
    /// run over [`PREDICT_PIECE`] rows or fewer at a time so that a large batch's activations
    /// stay in cache (the hypergradient's thousands of rows; see [`predict_pieces`]).
    pub fn predict(&self, x: &[f32], batch: usize) -> Vec<f32> {
        let (fan_in, outputs) = (self.sizes[0], self.sizes[self.layers()]);
        assert_eq!(x.len(), batch * fan_in, "input shape");
        let mut tape = MlpTape::default();
        let mut out = Vec::with_capacity(batch * outputs);
        for (start, rows) in predict_pieces(batch) {
            out.extend_from_slice(self.forward(&x[start * fan_in..(start + rows) * fan_in], rows, &mut tape));
        }
        out
    }

    /// Given d loss / d output (`batch x out`), write d loss / d params into `grad` (overwritten)
    /// and, if `input_grad`, d loss / d input into `tape.input_grad`.
    pub fn backward(&self, tape: &mut MlpTape, d_output: &[f32], grad: &mut [f32], input_grad: bool) {
        let (layers, batch) = (self.layers(), tape.batch);
        assert_eq!(grad.len(), self.params.len(), "gradient length");
        assert_eq!(d_output.len(), batch * self.sizes[layers], "output gradient shape");
        self.size_deltas(tape);
        tape.delta[layers].copy_from_slice(d_output);
        for l in (0..layers).rev() {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.offsets(l);
            let delta = &tape.delta[l + 1];
            let (gw, gb) = grad[w..b + fan_out].split_at_mut(fan_in * fan_out);
            // dW = input^T delta; db = column sums of delta.
            matmul(
                gw,
                &tape.activations[l],
                true,
                delta,
                false,
                fan_in,
                batch,
                fan_out,
                false,
            );
            gb.fill(0.0);
            for row in delta.chunks(fan_out) {
                for (g, d) in gb.iter_mut().zip(row) {
                    *g += d;
                }
            }
            if l == 0 && !input_grad {
                break;
            }
            self.delta_below(tape, l);
        }
        if input_grad {
            tape.input_grad.clear();
            tape.input_grad.extend_from_slice(&tape.delta[0]);
        }
    }

    /// Only d loss / d input (into `tape.input_grad`) for d loss / d output `d_output`: the
    /// chain of [`Mlp::backward`] without the parameter gradients, equal to its input gradient
    /// bit for bit with half the matrix products.
    pub fn input_gradient(&self, tape: &mut MlpTape, d_output: &[f32]) {
        let layers = self.layers();
        assert_eq!(d_output.len(), tape.batch * self.sizes[layers], "output gradient shape");
        self.size_deltas(tape);
        tape.delta[layers].copy_from_slice(d_output);
        for l in (0..layers).rev() {
            self.delta_below(tape, l);
        }
        tape.input_grad.clear();
        tape.input_grad.extend_from_slice(&tape.delta[0]);
    }

    /// The tape's deltas at this batch's sizes (every pass writes them before it reads them).
    fn size_deltas(&self, tape: &mut MlpTape) {
        let batch = tape.batch;
        let sized = tape.delta.len() == self.sizes.len()
            && tape.delta.iter().zip(&self.sizes).all(|(d, s)| d.len() == batch * s);
        if !sized {
            tape.delta = self.sizes.iter().map(|s| vec![0.0; batch * s]).collect();
        }
    }

    /// `delta[l] = delta[l + 1] W_l^T`, then through the ReLU of the layer below (none for the
    /// input).
    fn delta_below(&self, tape: &mut MlpTape, l: usize) {
        let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
        let (w, b) = self.offsets(l);
        let (lower, upper) = tape.delta.split_at_mut(l + 1);
        let below = &mut lower[l];
        matmul(
            below,
            &upper[0],
            false,
            &self.params[w..b],
            true,
            tape.batch,
            fan_out,
            fan_in,
            false,
        );
        if l > 0 {
            relu_mask(below, &tape.activations[l]);
        }
    }
}

/// The ReLU's derivative applied to `delta`: 0 where the unit's activation is not positive.
/// Written as a select that always stores, not a conditional store, so that it compiles to
/// vector compares and masks instead of a branch per element (it was an eighth of a training
/// step); the values are the same.
fn relu_mask(delta: &mut [f32], activations: &[f32]) {
    for (d, a) in delta.iter_mut().zip(activations) {
        *d = if *a <= 0.0 { 0.0 } else { *d };
    }
}

/// Polyak averaging of a target network: `target <- (1 - tau) target + tau source`.
pub fn polyak(target: &mut Mlp, source: &Mlp, tau: f32) {
    for (t, s) in target.params.iter_mut().zip(&source.params) {
        *t = (1.0 - tau) * *t + tau * s;
    }
}

/// One squared-error regression step's loss and gradient: `mean((f(x) - y)^2)`; returns the
/// loss and leaves d loss / d params in `grad`.
pub fn squared_error_gradient(
    net: &Mlp,
    x: &[f32],
    y: &[f32],
    batch: usize,
    tape: &mut MlpTape,
    d_output: &mut Vec<f32>,
    grad: &mut [f32],
) -> f32 {
    let out = net.forward(x, batch, tape);
    let n = out.len() as f32;
    d_output.clear();
    let mut loss = 0.0;
    for (o, t) in out.iter().zip(y) {
        let e = o - t;
        loss += e * e;
        d_output.push(2.0 * e / n);
    }
    net.backward(tape, d_output, grad, false);
    loss / n
}

/// The authors' "total loss" of a vector regression (their KL critic's V net): the mean
/// squared error times the number of outputs `D`, plus the mean squared error of the outputs'
/// sum, `mean_b [sum_d e_bd^2 + (sum_d e_bd)^2]` with `e = f(x) - y`; returns the loss and
/// leaves d loss / d params in `grad`. With one output it is twice the plain mean squared error.
pub fn total_squared_error_gradient(
    net: &Mlp,
    x: &[f32],
    y: &[f32],
    batch: usize,
    tape: &mut MlpTape,
    d_output: &mut Vec<f32>,
    grad: &mut [f32],
) -> f32 {
    let out = net.forward(x, batch, tape);
    let d = out.len() / batch;
    d_output.clear();
    let mut loss = 0.0;
    for (o, t) in out.chunks(d).zip(y.chunks(d)) {
        let sum: f32 = o.iter().zip(t).map(|(a, b)| a - b).sum();
        loss += sum * sum;
        for (a, b) in o.iter().zip(t) {
            let e = a - b;
            loss += e * e;
            d_output.push(2.0 * (e + sum) / batch as f32);
        }
    }
    net.backward(tape, d_output, grad, false);
    loss / batch as f32
}

impl Mlp {
    /// The critics' gradient penalty (the authors' code):
    /// `P = coefficient * mean_b max(||d f(x_b) / d x_b|| - threshold, 0)^2`, returned, with
    /// `dP / d params` written into `grad` (biases get 0: with ReLU the input gradient does not
    /// depend on them). For a vector output `f` is the sum of the outputs (what TensorFlow's
    /// `tf.gradients` of a vector differentiates, as the reference code does).
    ///
    /// The input gradient of a ReLU network is a product of weights and fixed masks,
    /// `v = W_0 (m_1 . (W_1 (m_2 . ... w_L)))`; its derivative is taken by running reverse mode
    /// back along that chain (the "backward of the backward"), two matrix products per layer.
    ///
    /// This entry runs the forward pass itself; [`Mlp::gradient_penalty_after_forward`] reuses
    /// one the caller has just run on the same inputs.
    pub fn gradient_penalty(
        &self,
        x: &[f32],
        batch: usize,
        coefficient: f32,
        threshold: f32,
        tape: &mut MlpTape,
        grad: &mut [f32],
    ) -> f32 {
        self.forward(x, batch, tape);
        match self.gradient_penalty_after_forward(coefficient, threshold, tape, grad) {
            Some(penalty) => penalty,
            None => {
                grad.fill(0.0);
                0.0
            }
        }
    }

    /// The penalty of [`Mlp::gradient_penalty`] on the inputs of the forward pass `tape` holds
    /// (its activations; a backward since then leaves them as they were). Only the input
    /// gradient is back-propagated (no parameter gradient is formed and thrown away), and when
    /// no row's input-gradient norm exceeds `threshold` the penalty and its gradient are
    /// exactly 0: then it returns `None` and leaves `grad` untouched, skipping the double
    /// backward. Otherwise `grad` is overwritten with `dP / d params`.
    pub fn gradient_penalty_after_forward(
        &self,
        coefficient: f32,
        threshold: f32,
        tape: &mut MlpTape,
        grad: &mut [f32],
    ) -> Option<f32> {
        let (layers, batch) = (self.layers(), tape.batch);
        assert_eq!(grad.len(), self.params.len(), "gradient length");
        // Backward with d out = 1 leaves delta[l] = d f / d act_l (masked) and delta[0] = v.
        self.size_deltas(tape);
        tape.delta[layers].fill(1.0);
        for l in (0..layers).rev() {
            self.delta_below(tape, l);
        }
        let d_in = self.sizes[0];
        let mut penalty = 0.0;
        let mut g = vec![0.0f32; batch * d_in];
        let mut active = false;
        for b in 0..batch {
            let v = &tape.delta[0][b * d_in..(b + 1) * d_in];
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            let excess = (norm - threshold).max(0.0);
            penalty += coefficient * excess * excess / batch as f32;
            if excess > 0.0 && norm > 0.0 {
                active = true;
                let scale = coefficient * 2.0 * excess / norm / batch as f32;
                for (gi, vi) in g[b * d_in..(b + 1) * d_in].iter_mut().zip(v) {
                    *gi = scale * vi;
                }
            }
        }
        if !active {
            return None;
        }
        grad.fill(0.0);
        for l in 0..layers {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.offsets(l);
            // delta[l] (before its mask) = delta[l + 1] W_l^T, so dP/dW_l = g^T delta[l + 1].
            matmul(
                &mut grad[w..b],
                &g,
                true,
                &tape.delta[l + 1],
                false,
                fan_in,
                batch,
                fan_out,
                false,
            );
            if l + 1 < layers {
                let mut next = vec![0.0f32; batch * fan_out];
                matmul(
                    &mut next,
                    &g,
                    false,
                    &self.params[w..b],
                    false,
                    batch,
                    fan_in,
                    fan_out,
                    false,
                );
                relu_mask(&mut next, &tape.activations[l + 1]);
                g = next;
            }
        }
        Some(penalty)
    }
}
