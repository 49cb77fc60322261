//! The tanh-squashed diagonal Gaussian policy head (SAC, and the actors of paper §6.2): the
//! network outputs a mean `m` and a log standard deviation `ls` per action dimension;
//! `u = m + exp(ls) eps`, `a = tanh(u)`. Log-density with the change of variables
//! (`log N(u; m, s) - sum log(1 - a^2 + 1e-6)`), its derivatives through the
//! reparameterisation, and the KL divergence of two such policies, which equals the KL of the
//! pre-tanh Gaussians because tanh is a bijection (used by KLAC / AC-BOPAH, eq. 11).

/// Clamp range of the log standard deviation.
pub const LOG_STD_MIN: f32 = -20.0;
pub const LOG_STD_MAX: f32 = 2.0;
/// The `1e-6` inside `log(1 - a^2 + 1e-6)`.
pub const SQUASH_EPS: f32 = 1e-6;
const HALF_LOG_2PI: f32 = 0.918_938_5;

/// One reparameterised sample of one action dimension, with what its gradients need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SquashedSample {
    /// The squashed action in (-1, 1).
    pub action: f32,
    /// This dimension's term of `log pi(a|s)`.
    pub log_prob: f32,
    /// `d log_prob / d m` and `d log_prob / d ls` (the noise held fixed).
    pub dlogp_dmean: f32,
    pub dlogp_dlogstd: f32,
    /// `d a / d m` and `d a / d ls`.
    pub da_dmean: f32,
    pub da_dlogstd: f32,
}

/// Clamp a raw log-std output; also returns whether the gradient passes (inside the range).
pub fn clamp_log_std(raw: f32) -> (f32, bool) {
    (
        raw.clamp(LOG_STD_MIN, LOG_STD_MAX),
        (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw),
    )
}

/// Sample one dimension with standard normal noise `eps`.
pub fn sample(mean: f32, log_std: f32, eps: f32) -> SquashedSample {
    let std = log_std.exp();
    let u = mean + std * eps;
    let a = u.tanh();
    let one_minus = 1.0 - a * a;
    let log_prob = -0.5 * eps * eps - log_std - HALF_LOG_2PI - (one_minus + SQUASH_EPS).ln();
    // d/du of -log(1 - tanh(u)^2 + e) = 2 a (1 - a^2) / (1 - a^2 + e).
    let dsquash_du = 2.0 * a * one_minus / (one_minus + SQUASH_EPS);
    SquashedSample {
        action: a,
        log_prob,
        dlogp_dmean: dsquash_du,
        dlogp_dlogstd: -1.0 + dsquash_du * std * eps,
        da_dmean: one_minus,
        da_dlogstd: one_minus * std * eps,
    }
}

/// `log pi(a|s)` of a given squashed action (for logged actions: `a` is clipped to
/// `1 - 1e-6` before `atanh`, as the reference does).
pub fn log_prob_of(mean: f32, log_std: f32, action: f32) -> f32 {
    let a = action.clamp(-1.0 + 1e-6, 1.0 - 1e-6);
    let u = a.atanh();
    let z = (u - mean) / log_std.exp();
    -0.5 * z * z - log_std - HALF_LOG_2PI - (1.0 - a * a + SQUASH_EPS).ln()
}

/// `KL(N(m1, s1) || N(m2, s2))` of one dimension, log standard deviations given (f64: the
/// hypergradient divides by small alphas).
pub fn gaussian_kl(m1: f64, ls1: f64, m2: f64, ls2: f64) -> f64 {
    let (v1, v2) = ((2.0 * ls1).exp(), (2.0 * ls2).exp());
    ls2 - ls1 + (v1 + (m1 - m2) * (m1 - m2)) / (2.0 * v2) - 0.5
}
