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

impl LoggedDecision {
    /// `ln pi(a|s) - ln mu(a|s)` (`-inf` where the target policy never takes the action).
    fn log_ratio(&self) -> f64 {
        self.target_prob.ln() - self.behaviour_prob.ln()
    }
}

/// `(PDIS, WPDIS)` of the episodes `pick` selects (indices, repeats allowed), with `step(i, t)`
/// episode `i`'s `(reward, log ratio)` at `t` (`None` past its end). The weights are kept as
/// log sums, so that long continuous trajectories, whose density ratios multiply to far beyond
/// f64's range, still give WPDIS (self-normalised at each step, so only differences of log
/// weights matter); PDIS takes the weights themselves, which may over- or underflow there.
fn estimates(
    pick: &[usize],
    horizon: usize,
    step: impl Fn(usize, usize) -> Option<(f64, f64)>,
    gamma: f64,
) -> (f64, f64) {
    let mut log_weights = vec![0.0f64; pick.len()];
    let mut rewards = vec![0.0f64; pick.len()];
    let (mut pdis, mut wpdis, mut discount) = (0.0, 0.0, 1.0);
    for t in 0..horizon {
        for (k, &i) in pick.iter().enumerate() {
            rewards[k] = match step(i, t) {
                Some((reward, log_ratio)) => {
                    log_weights[k] += log_ratio;
                    reward
                }
                None => 0.0,
            };
        }
        let top = log_weights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (mut num, mut den, mut plain) = (0.0, 0.0, 0.0);
        for (lw, r) in log_weights.iter().zip(&rewards) {
            plain += lw.exp() * r;
            if top > f64::NEG_INFINITY {
                let w = (lw - top).exp();
                num += w * r;
                den += w;
            }
        }
        pdis += discount * plain / pick.len() as f64;
        if den > 0.0 {
            wpdis += discount * num / den;
        }
        discount *= gamma;
    }
    (pdis, wpdis)
}

/// `(sum w)^2 / sum w^2` of weights given by their logs (0 when every weight is 0).
pub fn effective_sample_size(log_weights: &[f64]) -> f64 {
    let top = log_weights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if top == f64::NEG_INFINITY {
        return 0.0;
    }
    let (s, s2) = log_weights.iter().fold((0.0, 0.0), |(s, s2), lw| {
        let w = (lw - top).exp();
        (s + w, s2 + w * w)
    });
    s * s / s2
}

/// WPDIS and the effective sample size of the full-trajectory weights, for trajectories given
/// as rewards and `ln pi/mu` per step (continuous actions: density ratios, unclipped).
pub fn weighted_per_decision_estimate(rewards: &[Vec<f64>], log_ratios: &[Vec<f64>], gamma: f64) -> (f64, f64) {
    assert_eq!(rewards.len(), log_ratios.len(), "one ratio list per trajectory");
    let all: Vec<usize> = (0..rewards.len()).collect();
    let horizon = rewards.iter().map(Vec::len).max().unwrap_or(0);
    let step = |i: usize, t: usize| rewards[i].get(t).map(|&r| (r, log_ratios[i][t]));
    let (_, wpdis) = estimates(&all, horizon, step, gamma);
    let full: Vec<f64> = log_ratios.iter().map(|l| l.iter().sum()).collect();
    (wpdis, effective_sample_size(&full))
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
    let horizon = episodes.iter().map(Vec::len).max().unwrap_or(0);
    let step = |i: usize, t: usize| episodes[i].get(t).map(|d| (d.reward, d.log_ratio()));
    let (pdis, wpdis) = estimates(&all, horizon, step, gamma);
    let mut boot: Vec<f64> = (0..resamples)
        .map(|_| {
            let pick: Vec<usize> = (0..n).map(|_| rng.gen_range(0..n)).collect();
            estimates(&pick, horizon, step, gamma).1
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
        .map(|e| e.iter().map(LoggedDecision::log_ratio).sum())
        .collect();
    OffPolicyEstimate {
        pdis,
        wpdis,
        wpdis_ci_low: pct(0.025),
        wpdis_ci_high: pct(0.975),
        wpdis_std_error: std,
        effective_sample_size: effective_sample_size(&full),
        episodes: n,
    }
}
