//! Exact policy evaluation: `V^pi = (I - gamma P_pi)^-1 r_pi` (paper §3), the linear solve that
//! every other algorithm here builds on.

use super::mdp::FiniteMdp;
use crate::rl::linalg::{CsrMatrix, PolicySystem, SparseDiscountedSystem, DIRECT_MAX_STATES};
use crate::rl::sparse_lu::SparseLu;

/// Factor `I - gamma P_pi` for the given policy (direct sparse LU up to `DIRECT_MAX_STATES`
/// states, an iterative solver beyond).
pub fn policy_system(mdp: &FiniteMdp, pi: &[f64]) -> PolicySystem {
    let (n, na) = (mdp.states, mdp.actions);
    if n <= DIRECT_MAX_STATES {
        let layout = mdp.direct_layout();
        let lu = SparseLu::factor_assembled(layout.symbolic.clone(), |a| {
            for s in 0..n {
                a[layout.diag_pos[s] as usize] += 1.0;
                for act in 0..na {
                    let w = mdp.gamma * pi[s * na + act];
                    if w == 0.0 {
                        continue;
                    }
                    let k = s * na + act;
                    for e in mdp.row_ptr[k]..mdp.row_ptr[k + 1] {
                        a[layout.entry_pos[e] as usize] -= w * mdp.prob[e];
                    }
                }
            }
        });
        PolicySystem::Direct(lu)
    } else {
        let mut csr = CsrMatrix {
            rows: n,
            cols: n,
            row_ptr: Vec::with_capacity(n + 1),
            ..Default::default()
        };
        csr.row_ptr.push(0);
        let mut scratch: Vec<(usize, f64)> = Vec::new();
        for s in 0..n {
            scratch.clear();
            for a in 0..na {
                let w = pi[s * na + a];
                if w == 0.0 {
                    continue;
                }
                let (next, prob) = mdp.row(s, a);
                scratch.extend(next.iter().zip(prob).map(|(&s2, p)| (s2, w * p)));
            }
            scratch.sort_unstable_by_key(|e| e.0);
            let mut i = 0;
            while i < scratch.len() {
                let (c, mut v) = scratch[i];
                i += 1;
                while i < scratch.len() && scratch[i].0 == c {
                    v += scratch[i].1;
                    i += 1;
                }
                csr.col_idx.push(c as u32);
                csr.values.push(v);
            }
            csr.row_ptr.push(csr.col_idx.len());
        }
        PolicySystem::Sparse(SparseDiscountedSystem::new(mdp.gamma, csr))
    }
}

/// `r_pi(s) = sum_a pi(a|s) reward(s, a)`.
pub fn policy_reward(actions: usize, pi: &[f64], reward: &[f64]) -> Vec<f64> {
    pi.chunks(actions)
        .zip(reward.chunks(actions))
        .map(|(p, r)| p.iter().zip(r).map(|(p, r)| p * r).sum())
        .collect()
}

/// State and action values of `pi` for the given reward table.
pub fn evaluate_with_reward(mdp: &FiniteMdp, pi: &[f64], reward: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let system = policy_system(mdp, pi);
    let mut v = policy_reward(mdp.actions, pi, reward);
    system.solve(&mut v);
    let q = mdp.backup(reward, &v);
    (v, q)
}

/// `(V^pi, Q^pi)` in `mdp` with its own reward.
pub fn evaluate(mdp: &FiniteMdp, pi: &[f64]) -> (Vec<f64>, Vec<f64>) {
    evaluate_with_reward(mdp, pi, &mdp.reward)
}

/// `rho_M(pi) = V^pi(s0)`.
pub fn rho(mdp: &FiniteMdp, pi: &[f64]) -> f64 {
    let system = policy_system(mdp, pi);
    let mut v = policy_reward(mdp.actions, pi, &mdp.reward);
    system.solve(&mut v);
    v[mdp.initial_state]
}
