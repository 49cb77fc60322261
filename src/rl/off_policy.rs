//! Off-policy evaluation from logged episodes, reported with every trained policy: the
//! per-decision importance-sampling estimate of the target policy's discounted return and its
//! weighted (self-normalised) variant,
//!
//! `PDIS = 1/n sum_i sum_t gamma^t w_{i,t} r_{i,t}`,
//! `WPDIS = sum_t gamma^t (sum_i w_{i,t} r_{i,t}) / (sum_i w_{i,t})`,
//! `w_{i,t} = prod_{t' <= t} pi(a_{i,t'} | s_{i,t'}) / mu(a_{i,t'} | s_{i,t'})`,
//!
//! where an episode that has ended keeps its last weight and earns 0 (absorbing), with a
//! bootstrap over episodes for a 95% interval and the effective sample size of the full-episode
//! weights, `(sum w)^2 / sum w^2`.

use rand::Rng;

/// One logged step as the estimators need it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedDecision {
    pub reward: f64,
    /// `pi(a|s)` of the logged action under the evaluated policy.
    pub target_prob: f64,
    /// `mu(a|s)`, logged or modelled.
    pub behaviour_prob: f64,
}

/// An estimate with its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffPolicyEstimate {
    pub pdis: f64,
    pub wpdis: f64,
    /// Bootstrap 2.5% and 97.5% percentiles and standard deviation of WPDIS.
    pub wpdis_ci_low: f64,
    pub wpdis_ci_high: f64,
    pub wpdis_std_error: f64,
    pub effective_sample_size: f64,
    pub episodes: usize,
}

/// `(PDIS, WPDIS)` of the episodes `pick` selects (indices into `episodes`, repeats allowed).
fn estimates(episodes: &[Vec<LoggedDecision>], pick: &[usize], gamma: f64) -> (f64, f64) {
    let horizon = pick.iter().map(|&i| episodes[i].len()).max().unwrap_or(0);
    let mut weights = vec![1.0f64; pick.len()];
    let (mut pdis, mut wpdis, mut discount) = (0.0, 0.0, 1.0);
    for t in 0..horizon {
        let (mut num, mut den) = (0.0, 0.0);
        for (k, &i) in pick.iter().enumerate() {
            let reward = match episodes[i].get(t) {
                Some(d) => {
                    weights[k] *= d.target_prob / d.behaviour_prob;
                    d.reward
                }
                None => 0.0,
            };
            num += weights[k] * reward;
            den += weights[k];
        }
        pdis += discount * num / pick.len() as f64;
        if den > 0.0 {
            wpdis += discount * num / den;
        }
        discount *= gamma;
    }
    (pdis, wpdis)
}

/// Estimate the target policy's value from `episodes` (each non-empty), with `resamples`
/// bootstrap resamples drawn from `rng`.
pub fn off_policy_estimate(
    episodes: &[Vec<LoggedDecision>],
    gamma: f64,
    resamples: usize,
    rng: &mut impl Rng,
) -> OffPolicyEstimate {
    let n = episodes.len();
    let all: Vec<usize> = (0..n).collect();
    let (pdis, wpdis) = estimates(episodes, &all, gamma);
    let mut boot: Vec<f64> = (0..resamples)
        .map(|_| {
            let pick: Vec<usize> = (0..n).map(|_| rng.gen_range(0..n)).collect();
            estimates(episodes, &pick, gamma).1
        })
        .collect();
    boot.sort_by(f64::total_cmp);
    let pct = |p: f64| {
        if boot.is_empty() {
            f64::NAN
        } else {
            boot[((boot.len() - 1) as f64 * p).round() as usize]
        }
    };
    let mean = boot.iter().sum::<f64>() / boot.len().max(1) as f64;
    let std =
        (boot.iter().map(|b| (b - mean) * (b - mean)).sum::<f64>() / boot.len().max(2).saturating_sub(1) as f64).sqrt();
    let full: Vec<f64> = episodes
        .iter()
        .map(|e| e.iter().map(|d| d.target_prob / d.behaviour_prob).product())
        .collect();
    let (s, s2) = (full.iter().sum::<f64>(), full.iter().map(|w| w * w).sum::<f64>());
    OffPolicyEstimate {
        pdis,
        wpdis,
        wpdis_ci_low: pct(0.025),
        wpdis_ci_high: pct(0.975),
        wpdis_std_error: std,
        effective_sample_size: if s2 > 0.0 { s * s / s2 } else { 0.0 },
        episodes: n,
    }
}
