//! BasicRL: the optimal policy of the MLE MDP by (hard) policy iteration.

use crate::rl::tabular::evaluation::evaluate;
use crate::rl::tabular::mdp::{max_abs_diff, uniform_policy, FiniteMdp};

/// One-hot policy on the first maximum of `q` in every state.
pub fn greedy_policy(actions: usize, q: &[f64]) -> Vec<f64> {
    let mut pi = vec![0.0; q.len()];
    for (s, row) in q.chunks(actions).enumerate() {
        let mut best = 0;
        for a in 1..actions {
            if row[a] > row[best] {
                best = a;
            }
        }
        pi[s * actions + best] = 1.0;
    }
    pi
}

/// Policy iteration from the uniform policy; stops when the greedy policy is unchanged or the
/// values moved by less than `1e-8` (the reference's rule). Returns `(pi, V, Q)`.
pub fn policy_iteration(mdp: &FiniteMdp) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut pi = uniform_policy(mdp.states, mdp.actions);
    let mut v_old = vec![0.0; mdp.states];
    for _ in 0..100_000 {
        let (v, q) = evaluate(mdp, &pi);
        let pi_new = greedy_policy(mdp.actions, &q);
        if pi == pi_new || max_abs_diff(&v, &v_old) < 1e-8 {
            return (pi, v, q);
        }
        v_old = v;
        pi = pi_new;
    }
    let (v, q) = evaluate(mdp, &pi);
    (pi, v, q)
}

/// BasicRL: solve the MLE MDP without regularisation.
pub fn basic_rl(mle: &FiniteMdp) -> Vec<f64> {
    policy_iteration(mle).0
}
