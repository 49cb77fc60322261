//! Reward-adjusted MDP: penalise rarely seen pairs, `R - kappa / sqrt(N(s, a) + 1e-5)`, then
//! solve like BasicRL.

use super::basic_rl::policy_iteration;
use crate::rl::tabular::mdp::FiniteMdp;

pub fn ramdp(mle: &FiniteMdp, pair_count: &[f64], kappa: f64) -> Vec<f64> {
    let reward: Vec<f64> = mle
        .reward
        .iter()
        .zip(pair_count)
        .map(|(r, n)| r - kappa / (n + 1e-5).sqrt())
        .collect();
    policy_iteration(&mle.with_reward(reward)).0
}
