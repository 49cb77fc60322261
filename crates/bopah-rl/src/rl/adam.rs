//! Adam (Kingma and Ba), with optional decoupled weight decay (AdamW; Loshchilov and Hutter), on a
//! flat parameter vector. It is the one optimiser of the project: every network's weights (f32),
//! the continuous alpha's log-parameters (f64, eq. 17's hypergradient) and the tabular paper
//! profile's `log psi` (f64). Hyperparameters are optax's and the authors' defaults:
//! `b1 = 0.9`, `b2 = 0.999`, `eps = 1e-8`.
//!
//! One step, with `t` the step count after the increment:
//! `m <- b1 m + (1 - b1) g`, `v <- b2 v + (1 - b2) g^2`,
//! `m_hat = m / (1 - b1^t)`, `v_hat = v / (1 - b2^t)` (optax's bias correction, a division),
//! then `p <- p - lr (m_hat / (sqrt(v_hat) + eps) + wd p)` to descend, or
//! `p <- p + lr m_hat / (sqrt(v_hat) + eps)` to ascend. The tabular and continuous alpha ascents
//! compute exactly what they computed before this one type replaced their own loops (the
//! networks' optimiser multiplied by the reciprocals before, so its results moved by rounding).

use num_traits::Float;
use serde::{Deserialize, Serialize};

/// Optimiser state and hyperparameters. The state (`step`, `m`, `v`) is what checkpoints keep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound(deserialize = "F: Float + Deserialize<'de>"))]
pub struct Adam<F> {
    pub learning_rate: F,
    /// Decoupled weight decay of [`Adam::descend`]; 0 (plain Adam) unless set.
    #[serde(default = "zero")]
    pub weight_decay: F,
    pub step: u64,
    pub m: Vec<F>,
    pub v: Vec<F>,
}

fn zero<F: Float>() -> F {
    F::zero()
}

fn constant<F: Float>(x: f64) -> F {
    F::from(x).expect("a float constant")
}

impl<F: Float> Adam<F> {
    /// Plain Adam over `parameters` values.
    pub fn new(parameters: usize, learning_rate: F) -> Self {
        Adam {
            learning_rate,
            weight_decay: F::zero(),
            step: 0,
            m: vec![F::zero(); parameters],
            v: vec![F::zero(); parameters],
        }
    }

    /// AdamW: the same, with decoupled weight decay `weight_decay` in [`Adam::descend`].
    pub fn with_weight_decay(self, weight_decay: F) -> Self {
        Adam { weight_decay, ..self }
    }

    /// Advance the moments by `grad` and set each parameter to `update(p, m_hat, sqrt(v_hat) + eps)`.
    fn advance(&mut self, params: &mut [F], grad: &[F], update: impl Fn(F, F, F) -> F) {
        assert_eq!(grad.len(), self.m.len(), "Adam: gradient length");
        assert_eq!(params.len(), grad.len(), "Adam: parameter length");
        let (b1, b2, eps) = (constant::<F>(0.9), constant::<F>(0.999), constant::<F>(1e-8));
        let one = F::one();
        self.step += 1;
        let t = i32::try_from(self.step).unwrap_or(i32::MAX);
        let (c1, c2) = (one - b1.powi(t), one - b2.powi(t));
        let step = Moments { b1, b2, eps, c1, c2 };
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked just above).
            unsafe { step.apply_avx(params, grad, &mut self.m, &mut self.v, update) };
            return;
        }
        step.apply(params, grad, &mut self.m, &mut self.v, update);
    }

    /// One step down `grad` (a loss gradient), with the weight decay.
    pub fn descend(&mut self, params: &mut [F], grad: &[F]) {
        let (lr, wd) = (self.learning_rate, self.weight_decay);
        self.advance(params, grad, |p, m_hat, denominator| {
            p - lr * (m_hat / denominator + wd * p)
        });
    }

    /// One step up `grad` (an objective's gradient, such as a hypergradient), without decay.
    pub fn ascend(&mut self, params: &mut [F], grad: &[F]) {
        let lr = self.learning_rate;
        self.advance(params, grad, |p, m_hat, denominator| p + lr * m_hat / denominator);
    }
}

/// One step's constants: the decay rates, `eps` and the two bias corrections.
#[derive(Clone, Copy)]
struct Moments<F> {
    b1: F,
    b2: F,
    eps: F,
    c1: F,
    c2: F,
}

impl<F: Float> Moments<F> {
    /// The moments and parameters, element by element.
    #[inline(always)]
    fn apply(self, params: &mut [F], grad: &[F], m: &mut [F], v: &mut [F], update: impl Fn(F, F, F) -> F) {
        let Moments { b1, b2, eps, c1, c2 } = self;
        let one = F::one();
        for (((p, &g), m), v) in params.iter_mut().zip(grad).zip(m).zip(v) {
            *m = b1 * *m + (one - b1) * g;
            *v = b2 * *v + (one - b2) * g * g;
            *p = update(*p, *m / c1, (*v / c2).sqrt() + eps);
        }
    }

    /// [`Moments::apply`] compiled for AVX: eight `f32` lanes instead of four, for the loop's
    /// divisions and square roots. The same operations in the same order (IEEE division and
    /// square root are correctly rounded at every width, and nothing is fused), so the same
    /// bits: tested against [`Moments::apply`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn apply_avx(self, params: &mut [F], grad: &[F], m: &mut [F], v: &mut [F], update: impl Fn(F, F, F) -> F) {
        self.apply(params, grad, m, v, update);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX loop against the plain one, on gradients of every magnitude (subnormals, zeros,
    /// large values), over several steps of both directions.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx_loop_gives_the_plain_loops_bits() {
        if !std::arch::is_x86_feature_detected!("avx") {
            return;
        }
        let n = 1003;
        let grad = |s: usize| -> Vec<f32> {
            (0..n)
                .map(|i| {
                    let x = ((i * 7919 + s * 104_729) as f32 * 0.618).sin();
                    x * 10f32.powi((i % 45) as i32 - 40)
                })
                .collect()
        };
        let (mut plain, mut wide) = (vec![0.0f32; n], vec![0.0f32; n]);
        let (mut pm, mut pv, mut wm, mut wv) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
        for s in 1..=5u32 {
            let (c1, c2) = (1.0 - 0.9f32.powi(s as i32), 1.0 - 0.999f32.powi(s as i32));
            let step = Moments {
                b1: 0.9f32,
                b2: 0.999,
                eps: 1e-8,
                c1,
                c2,
            };
            let update = |p: f32, m: f32, d: f32| p - 3e-4 * (m / d + 1e-2 * p);
            let g = grad(s as usize);
            step.apply(&mut plain, &g, &mut pm, &mut pv, update);
            // SAFETY: AVX checked above.
            unsafe { step.apply_avx(&mut wide, &g, &mut wm, &mut wv, update) };
        }
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&plain), bits(&wide), "parameters");
        assert_eq!(bits(&pm), bits(&wm), "first moments");
        assert_eq!(bits(&pv), bits(&wv), "second moments");
    }

    #[test]
    fn constants_are_the_literals_in_both_precisions() {
        assert_eq!(constant::<f32>(0.9), 0.9f32);
        assert_eq!(constant::<f32>(0.999), 0.999f32);
        assert_eq!(constant::<f32>(1e-8), 1e-8f32);
        assert_eq!(constant::<f64>(0.999), 0.999f64);
    }

    /// Two steps against the closed form, written out independently.
    #[test]
    fn two_steps_match_the_closed_form() {
        let (lr, g1, g2, p0) = (0.1f64, 2.0f64, -1.0f64, 0.5f64);
        let mut adam = Adam::new(1, lr);
        let mut p = [p0];
        adam.descend(&mut p, &[g1]);
        // Step 1: m = 0.1 g, v = 0.001 g^2, both corrections exact: u = g / (|g| + eps).
        let u1 = g1 / (g1.abs() + 1e-8);
        assert!((p[0] - (p0 - lr * u1)).abs() < 1e-15);
        adam.descend(&mut p, &[g2]);
        let m = 0.9 * 0.1 * g1 + 0.1 * g2;
        let v = 0.999 * 0.001 * g1 * g1 + 0.001 * g2 * g2;
        let u2 = (m / (1.0 - 0.81)) / ((v / (1.0 - 0.999f64 * 0.999)).sqrt() + 1e-8);
        assert!(
            (p[0] - (p0 - lr * u1 - lr * u2)).abs() < 1e-14,
            "{} vs {}",
            p[0],
            p0 - lr * u1 - lr * u2
        );
        assert_eq!(adam.step, 2);
    }

    #[test]
    fn ascent_mirrors_descent_and_decay_shrinks() {
        let mut up = Adam::new(3, 0.01f32);
        let mut down = Adam::new(3, 0.01f32);
        let (mut a, mut b) = ([1.0f32, -2.0, 3.0], [1.0f32, -2.0, 3.0]);
        let g = [0.3f32, -0.7, 0.0];
        up.ascend(&mut a, &g);
        let neg: Vec<f32> = g.iter().map(|x| -x).collect();
        down.descend(&mut b, &neg);
        assert_eq!(a, b);
        // Zero gradient with decay: p shrinks by lr * wd * p exactly.
        let mut decayed = Adam::new(1, 0.5f32).with_weight_decay(0.1);
        let mut p = [4.0f32];
        decayed.descend(&mut p, &[0.0]);
        assert_eq!(p[0], 4.0 - 0.5 * (0.0 + 0.1 * 4.0));
    }

    #[test]
    fn old_state_without_weight_decay_deserialises() {
        let adam: Adam<f64> = serde_json::from_str(r#"{"learning_rate":0.01,"step":3,"m":[1.0],"v":[2.0]}"#).unwrap();
        assert_eq!(adam.weight_decay, 0.0);
        assert_eq!(adam.step, 3);
    }
}
