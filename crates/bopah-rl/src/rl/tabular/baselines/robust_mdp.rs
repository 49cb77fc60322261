//! Robust MDP: value iteration against the worst transition in an L1 ball of radius
//! `e(s, a) = sqrt(2 / N (log(S A / delta) + S log 2))` around the MLE row (100 when unseen).

use super::basic_rl::greedy_policy;
use crate::rl::tabular::mdp::FiniteMdp;

/// The L1 radius of the plausible set for a pair seen `n` times.
pub fn radius(states: usize, actions: usize, n: f64, delta: f64) -> f64 {
    if n == 0.0 {
        100.0
    } else {
        (2.0 / n * (((states * actions) as f64 / delta).ln() + states as f64 * 2f64.ln())).sqrt()
    }
}

/// `min_p p . v` over the L1 ball around `p` (dense, modified in place), by the reference's
/// greedy mass shift along `order` (states by increasing `v`).
fn worst_case(p: &mut [f64], order: &[usize], e: f64) {
    let n = p.len();
    let (mut left, mut right) = (0usize, n - 1);
    p[order[right]] -= e / 2.0;
    p[order[left]] += e / 2.0;
    loop {
        if p[order[left]] > 1.0 && left + 1 < n {
            p[order[left + 1]] += p[order[left]] - 1.0;
            p[order[left]] = 1.0;
            left += 1;
        } else if p[order[right]] < 0.0 && right > 0 {
            p[order[right - 1]] += p[order[right]];
            p[order[right]] = 0.0;
            right -= 1;
        } else {
            break;
        }
    }
    let sum: f64 = p.iter().sum();
    p.iter_mut().for_each(|x| *x /= sum);
}

/// Robust value iteration from `V = 0` until `max |V_new - V| < 1e-8`; greedy policy in the last
/// accepted `Q`.
pub fn robust_mdp(mle: &FiniteMdp, pair_count: &[f64], delta: f64) -> Vec<f64> {
    let (ns, na) = (mle.states, mle.actions);
    let radii: Vec<f64> = pair_count.iter().map(|&n| radius(ns, na, n, delta)).collect();
    let mut v = vec![0.0; ns];
    let mut q = vec![0.0; ns * na];
    let mut q_new = vec![0.0; ns * na];
    let mut p = vec![0.0; ns];
    let mut order: Vec<usize> = (0..ns).collect();
    for _ in 0..1_000_000 {
        order.sort_by(|&i, &j| v[i].partial_cmp(&v[j]).unwrap().then(i.cmp(&j)));
        for s in 0..ns {
            for a in 0..na {
                p.iter_mut().for_each(|x| *x = 0.0);
                let (next, prob) = mle.row(s, a);
                for (&s2, &pr) in next.iter().zip(prob) {
                    p[s2] += pr;
                }
                let k = s * na + a;
                worst_case(&mut p, &order, radii[k]);
                let ev: f64 = p.iter().zip(&v).map(|(p, v)| p * v).sum();
                q_new[k] = mle.reward[k] + mle.gamma * ev;
            }
        }
        let v_new: Vec<f64> = q_new
            .chunks(na)
            .map(|r| r.iter().cloned().fold(f64::NEG_INFINITY, f64::max))
            .collect();
        let change = v.iter().zip(&v_new).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        if change < 1e-8 {
            break;
        }
        v = v_new;
        std::mem::swap(&mut q, &mut q_new);
    }
    greedy_policy(na, &q)
}
