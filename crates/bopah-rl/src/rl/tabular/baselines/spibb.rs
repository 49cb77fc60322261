//! Safe Policy Improvement with Baseline Bootstrapping (Laroche et al., 2019).
//!
//! Pairs seen fewer than `N_wedge` times are "bootstrapped". Pi_b-SPIBB keeps the behaviour
//! probability on them and gives the rest of the state's mass to the best non-bootstrapped
//! action; Pi_<=b-SPIBB only caps them at the behaviour probability, filling actions in order of
//! decreasing `Q`.

use crate::rl::tabular::evaluation::evaluate;
use crate::rl::tabular::mdp::{max_abs_diff, FiniteMdp};

fn iterate(mle: &FiniteMdp, behaviour: &[f64], improve: impl Fn(usize, &[f64], &mut [f64])) -> Vec<f64> {
    let na = mle.actions;
    let mut pi = behaviour.to_vec();
    let mut v_old = vec![0.0; mle.states];
    for _ in 0..100_000 {
        let (v, q) = evaluate(mle, &pi);
        let mut pi_new = behaviour.to_vec();
        for s in 0..mle.states {
            improve(s, &q[s * na..(s + 1) * na], &mut pi_new[s * na..(s + 1) * na]);
        }
        if max_abs_diff(&pi, &pi_new) < 1e-8 || max_abs_diff(&v_old, &v) < 1e-8 {
            break;
        }
        pi = pi_new;
        v_old = v;
    }
    pi
}

/// Pi_b-SPIBB with threshold `n_wedge` (a pair is trusted when `N(s, a) >= n_wedge`).
pub fn spibb(mle: &FiniteMdp, behaviour: &[f64], pair_count: &[f64], n_wedge: f64) -> Vec<f64> {
    let na = mle.actions;
    iterate(mle, behaviour, |s, q, row| {
        let counts = &pair_count[s * na..(s + 1) * na];
        let mut best: Option<usize> = None;
        for a in 0..na {
            if counts[a] >= n_wedge {
                row[a] = 0.0;
                if best.is_none_or(|b| q[a] > q[b]) {
                    best = Some(a);
                }
            }
        }
        if let Some(b) = best {
            let kept: f64 = row.iter().sum();
            row[b] = 1.0 - kept;
        }
    })
}

/// Pi_<=b-SPIBB: bootstrapped pairs get at most `mu(a|s)`, trusted ones anything.
pub fn spibb_leq(mle: &FiniteMdp, behaviour: &[f64], pair_count: &[f64], n_wedge: f64) -> Vec<f64> {
    let na = mle.actions;
    iterate(mle, behaviour, |s, q, row| {
        let counts = &pair_count[s * na..(s + 1) * na];
        let mu: Vec<f64> = row.to_vec();
        let mut order: Vec<usize> = (0..na).collect();
        order.sort_by(|&i, &j| q[j].partial_cmp(&q[i]).unwrap().then(i.cmp(&j)));
        let mut remaining = 1.0f64;
        for &a in &order {
            let take = if counts[a] >= n_wedge {
                remaining
            } else {
                mu[a].min(remaining)
            };
            row[a] = take;
            remaining -= take;
        }
    })
}
