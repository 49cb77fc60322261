//! AC-BOPAH's hypergradient (paper Theorem 5.1, eq. 17-18): the derivative of the validation
//! return with respect to the linear alpha parameters `xi` of eq. 13, from the current actor
//! and critics, estimated off-policy along the validation trajectories.
//!
//! Per state (eq. 17, with `alpha = xi . phi(s)`, `Q~ = Q_r + xi . Q_kl` and eq. 15's
//! `grad_xi Q~ = Q_kl`):
//!
//! `chi(s) = Cov_{a ~ pi}[alpha Q_kl(s, a) - phi(s) Q~(s, a), Q_valid(s, a)] / alpha^2`,
//!
//! element-wise in the vector `Q_kl`, with the unbiased sample covariance of the critics at
//! actions drawn from the policy. With one global alpha (`phi = 1`) this is
//! `-Cov[Q_r, Q_valid] / alpha^2`: the paper's eq. 12 prints `1 / alpha`, which is the
//! derivative with respect to `log alpha` (the parameter the reference code ascends).
//!
//! Along a validation trajectory (eq. 18) the state at step `t` is reweighted by the clipped
//! product of the ratios of the actions before it, `w_t = exp(clip(sum_{k < t} log pi/mu,
//! -c, c))`, `w_0 = 1`. Where the discount goes is an [`ImportanceWeights`] rule: the authors'
//! code sums `log gamma` into the clipped log weight (`exp(clip(sum_{k < t} [log pi/mu +
//! log gamma]))`, so a clipped weight stops decaying with `t`), the other rule multiplies
//! `gamma^t` outside the clip. The action at `t` takes no ratio: `chi(s_t)` already averages
//! over `a ~ pi`. Returns are weighted the per-decision way, with the ratio of step `t`
//! included, under the same rule.

/// Where the discount enters a clipped importance weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImportanceWeights {
    /// `exp(clip(sum [log pi/mu + log gamma]))`: the authors' code (the reference profile).
    #[default]
    DiscountInsideClip,
    /// `gamma^t exp(clip(sum log pi/mu))` (the paper profile).
    DiscountOutsideClip,
}

impl ImportanceWeights {
    /// The weight of a log ratio sum `log_ratio` at discount power `t` (`log_gamma = ln gamma`).
    fn weight(self, log_ratio: f64, t: usize, log_gamma: f64, log_clip: f64) -> f64 {
        let discount = t as f64 * log_gamma;
        match self {
            ImportanceWeights::DiscountInsideClip => (log_ratio + discount).clamp(-log_clip, log_clip).exp(),
            ImportanceWeights::DiscountOutsideClip => discount.exp() * log_ratio.clamp(-log_clip, log_clip).exp(),
        }
    }
}

/// Unbiased sample covariances `Cov[f_d, g]` of vector samples `f` (`n x dims`, row-major)
/// with scalar samples `g` (`n`), in f64.
pub fn covariance(f: &[f32], dims: usize, g: &[f32]) -> Vec<f64> {
    let n = g.len();
    assert_eq!(f.len(), n * dims, "covariance shapes");
    assert!(n >= 2, "a sample covariance needs two samples");
    let g_mean = g.iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64;
    let mut f_mean = vec![0.0f64; dims];
    for row in f.chunks(dims) {
        for (m, &x) in f_mean.iter_mut().zip(row) {
            *m += f64::from(x) / n as f64;
        }
    }
    let mut cov = vec![0.0f64; dims];
    for (row, &gv) in f.chunks(dims).zip(g) {
        let dg = f64::from(gv) - g_mean;
        for d in 0..dims {
            cov[d] += (f64::from(row[d]) - f_mean[d]) * dg;
        }
    }
    for c in &mut cov {
        *c /= (n - 1) as f64;
    }
    cov
}

/// `chi(s) = d rho_valid / d xi` at one state (the integrand of eq. 17) from critic values at
/// `n` actions sampled from the policy there: `q_reward` (`n`), `q_kl` (`n x |xi|`), `q_valid`
/// (`n`); `phi` the state's features, `xi` the current parameters.
pub fn state_hypergradient(phi: &[f64], xi: &[f64], q_reward: &[f32], q_kl: &[f32], q_valid: &[f32]) -> Vec<f64> {
    let dims = xi.len();
    assert_eq!(phi.len(), dims, "features and xi");
    let alpha: f64 = phi.iter().zip(xi).map(|(p, x)| p * x).sum();
    let mut f = Vec::with_capacity(q_kl.len());
    for (row, &qr) in q_kl.chunks(dims).zip(q_reward) {
        let regularised = f64::from(qr) + row.iter().zip(xi).map(|(&q, x)| f64::from(q) * x).sum::<f64>();
        for d in 0..dims {
            f.push((alpha * f64::from(row[d]) - phi[d] * regularised) as f32);
        }
    }
    covariance(&f, dims, q_valid)
        .into_iter()
        .map(|c| c / (alpha * alpha))
        .collect()
}

/// The discounted, clipped state weights of eq. 18 along one trajectory: `gamma^t w_t` with
/// `w_t = exp(clip(sum_{k < t} log_ratios[k], -log_clip, log_clip))` (so the first is 1), the
/// discount placed by `rule`.
pub fn clipped_state_weights(log_ratios: &[f64], gamma: f64, log_clip: f64, rule: ImportanceWeights) -> Vec<f64> {
    let (mut acc, log_gamma) = (0.0f64, gamma.ln());
    log_ratios
        .iter()
        .enumerate()
        .map(|(t, r)| {
            let w = rule.weight(acc, t, log_gamma, log_clip);
            acc += r;
            w
        })
        .collect()
}

/// Eq. 18: `1/N sum_n sum_t gamma^t w^n_t chi(s^n_t)` (the discount placed by `rule`), with
/// `chi[n][t]` each state's [`state_hypergradient`] and `log_ratios[n][t] = log pi(a_t|s_t) -
/// log mu(a_t|s_t)`. The trainer sums eq. 18 itself state by state (so that it can draw states);
/// this whole-trajectory form is kept as the test oracle it is checked against.
pub fn trajectory_hypergradient(
    chi: &[Vec<Vec<f64>>],
    log_ratios: &[Vec<f64>],
    gamma: f64,
    log_clip: f64,
    rule: ImportanceWeights,
) -> Vec<f64> {
    assert_eq!(chi.len(), log_ratios.len(), "one ratio list per trajectory");
    let dims = chi.iter().flatten().next().map_or(0, Vec::len);
    let mut total = vec![0.0f64; dims];
    for (states, ratios) in chi.iter().zip(log_ratios) {
        for (c, w) in states.iter().zip(clipped_state_weights(ratios, gamma, log_clip, rule)) {
            for (total, v) in total.iter_mut().zip(c) {
                *total += w * v;
            }
        }
    }
    let n = chi.len().max(1) as f64;
    total.into_iter().map(|t| t / n).collect()
}

/// The clipped per-decision importance-sampling estimate of the policy's discounted return on
/// the validation trajectories: `1/N sum_n sum_t gamma^t w^n_{0:t} r^n_t` with
/// `w_{0:t} = exp(clip(sum_{k <= t} log pi/mu, -log_clip, log_clip))` (the discount placed by
/// `rule`).
pub fn clipped_is_return(
    rewards: &[Vec<f64>],
    log_ratios: &[Vec<f64>],
    gamma: f64,
    log_clip: f64,
    rule: ImportanceWeights,
) -> f64 {
    assert_eq!(rewards.len(), log_ratios.len(), "one ratio list per trajectory");
    let mut total = 0.0;
    let log_gamma = gamma.ln();
    for (rs, ratios) in rewards.iter().zip(log_ratios) {
        let mut acc = 0.0f64;
        for (t, (r, lr)) in rs.iter().zip(ratios).enumerate() {
            acc += lr;
            total += rule.weight(acc, t, log_gamma, log_clip) * r;
        }
    }
    total / rewards.len().max(1) as f64
}
