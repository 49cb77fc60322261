//! The AC-BOPAH hypergradient estimator (eq. 17-18) against a brute-force derivative.
//!
//! The problem: two steps of a linear-Gaussian system where every quantity of Theorem 5.1 has a
//! closed form or a 1-D integral. Step 0 takes `a0`, rewarded `-k0 (a0 - b0)^2`; the state
//! becomes `s1 = a0`; step 1 takes `a1`, rewarded `-k1 (a1 - s1 - c1)^2`, and the episode ends.
//! The behaviour policy is `N(0, 1)` at both steps. The validation MDP has other targets (`b0v`,
//! `c1v`). Features: `phi(s0) = [0.7, 0.3]`, `phi(s1) = [0.2, 0.8]`, so `alpha` differs between
//! the steps and both entries of `xi` act on both.
//!
//! The KL-regularised optimum at step 1 is Gaussian (precision `1 + 2 k1 / alpha1`); at step 0
//! it is `mu(a0) exp(Q~(a0) / alpha0)`, normalised on a fine grid. `rho_valid(xi)` is a 1-D
//! integral; its central finite difference is the brute force. The estimator sees only critic
//! values at sampled actions, as in training.

use bopah::rl::continuous::alpha::{AlphaParameters, REFERENCE_IND_BOUNDS};
use bopah::rl::continuous::hypergradient::{
    clipped_is_return, clipped_state_weights, state_hypergradient, trajectory_hypergradient, ImportanceWeights,
};

const OUTSIDE: ImportanceWeights = ImportanceWeights::DiscountOutsideClip;
const INSIDE: ImportanceWeights = ImportanceWeights::DiscountInsideClip;

const GAMMA: f64 = 0.9;
const PHI0: [f64; 2] = [0.7, 0.3];
const PHI1: [f64; 2] = [0.2, 0.8];
const K0: f64 = 1.0;
const B0: f64 = 0.8;
const B0V: f64 = 0.5;
const K1: f64 = 1.5;
const C1: f64 = -0.5;
const C1V: f64 = -0.2;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Step 1's optimal policy at `s1`: (mean, variance), its KL to N(0, 1), E r1, E r1_valid.
fn step1(xi: &[f64], s1: f64) -> (f64, f64, f64, f64, f64) {
    let alpha1 = dot(&PHI1, xi);
    let precision = 1.0 + 2.0 * K1 / alpha1;
    let var = 1.0 / precision;
    let mean = 2.0 * K1 * (s1 + C1) / alpha1 * var;
    let kl = 0.5 * (var + mean * mean - 1.0 - var.ln());
    let er = -K1 * ((mean - s1 - C1).powi(2) + var);
    let er_valid = -K1 * ((mean - s1 - C1V).powi(2) + var);
    (mean, var, kl, er, er_valid)
}

/// `Q~(s0, a0) = r0 + gamma V_soft(s1 = a0)`.
fn regularised_q0(xi: &[f64], a0: f64) -> f64 {
    let (_, _, kl, er, _) = step1(xi, a0);
    -K0 * (a0 - B0).powi(2) + GAMMA * (er - dot(&PHI1, xi) * kl)
}

fn grid() -> Vec<f64> {
    (0..=40_000).map(|i| -10.0 + 20.0 * i as f64 / 40_000.0).collect()
}

/// Unnormalised log-density of step 0's optimal policy.
fn log_pi0(xi: &[f64], a0: f64) -> f64 {
    -0.5 * a0 * a0 + regularised_q0(xi, a0) / dot(&PHI0, xi)
}

/// `log` of the normaliser of [`log_pi0`].
fn log_normaliser(xi: &[f64]) -> f64 {
    let g = grid();
    let h = g[1] - g[0];
    let max = g.iter().map(|&a| log_pi0(xi, a)).fold(f64::MIN, f64::max);
    let z: f64 = g.iter().map(|&a| (log_pi0(xi, a) - max).exp() * h).sum();
    max + z.ln()
}

/// `rho_valid(xi)`: the optimal policy's expected validation return.
fn validation_return(xi: &[f64]) -> f64 {
    let g = grid();
    let max = g.iter().map(|&a| log_pi0(xi, a)).fold(f64::MIN, f64::max);
    let (mut num, mut den) = (0.0, 0.0);
    for &a in &g {
        let w = (log_pi0(xi, a) - max).exp();
        let (_, _, _, _, er_valid) = step1(xi, a);
        num += w * (-K0 * (a - B0V).powi(2) + GAMMA * er_valid);
        den += w;
    }
    num / den
}

/// `n` stratified samples (quantiles at `(i + 0.5) / n`) of a density given on the grid.
fn quantiles(log_density: impl Fn(f64) -> f64, n: usize) -> Vec<f64> {
    let g = grid();
    let max = g.iter().map(|&a| log_density(a)).fold(f64::MIN, f64::max);
    let w: Vec<f64> = g.iter().map(|&a| (log_density(a) - max).exp()).collect();
    let total: f64 = w.iter().sum();
    let mut out = Vec::with_capacity(n);
    let (mut acc, mut j) = (0.0, 0);
    for i in 0..n {
        let target = (i as f64 + 0.5) / n as f64 * total;
        while j < g.len() - 1 && acc + w[j] < target {
            acc += w[j];
            j += 1;
        }
        out.push(g[j]);
    }
    out
}

/// `chi(s0)` from critic values at `n` policy actions.
fn chi0(xi: &[f64], n: usize) -> Vec<f64> {
    let (mut qr, mut qkl, mut qv) = (Vec::new(), Vec::new(), Vec::new());
    for a0 in quantiles(|a| log_pi0(xi, a), n) {
        let (_, _, kl, er, er_valid) = step1(xi, a0);
        qr.push((-K0 * (a0 - B0).powi(2) + GAMMA * er) as f32);
        // Q_kl = E sum_{t >= 1} gamma^t (-phi(s_t) KL_t).
        qkl.extend(PHI1.iter().map(|p| (-GAMMA * p * kl) as f32));
        qv.push((-K0 * (a0 - B0V).powi(2) + GAMMA * er_valid) as f32);
    }
    state_hypergradient(&PHI0, xi, &qr, &qkl, &qv)
}

/// `chi(s1)` from `n` policy actions at `s1` (the last step: `Q_kl = 0`).
fn chi1(xi: &[f64], s1: f64, z: &[f64]) -> Vec<f64> {
    let (mean, var, ..) = step1(xi, s1);
    let (mut qr, mut qkl, mut qv) = (Vec::new(), Vec::new(), Vec::new());
    for &zi in z {
        let a1 = mean + var.sqrt() * zi;
        qr.push((-K1 * (a1 - s1 - C1).powi(2)) as f32);
        qkl.extend([0.0f32, 0.0]);
        qv.push((-K1 * (a1 - s1 - C1V).powi(2)) as f32);
    }
    state_hypergradient(&PHI1, xi, &qr, &qkl, &qv)
}

fn finite_difference_xi(xi: &[f64]) -> Vec<f64> {
    (0..xi.len())
        .map(|k| {
            let h = 1e-4 * xi[k];
            let (mut up, mut down) = (xi.to_vec(), xi.to_vec());
            up[k] += h;
            down[k] -= h;
            (validation_return(&up) - validation_return(&down)) / (2.0 * h)
        })
        .collect()
}

fn assert_close(estimate: &[f64], brute: &[f64], rel: f64, what: &str) {
    let scale = brute.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 1e-3, "{what}: the derivative is not trivially zero ({brute:?})");
    for (e, b) in estimate.iter().zip(brute) {
        assert!(
            (e - b).abs() <= rel * scale,
            "{what}: estimate {estimate:?} vs brute force {brute:?}"
        );
    }
}

#[test]
fn the_on_policy_hypergradient_matches_a_finite_difference_of_the_validation_return() {
    let z = quantiles(|x| -0.5 * x * x, 2000);
    for xi in [vec![1.3, 0.8], vec![0.4, 2.5]] {
        let c0 = chi0(&xi, 20_000);
        // Trajectories [s0, s1 = a0] with a0 stratified from the policy: on-policy, ratios 0.
        let starts = quantiles(|a| log_pi0(&xi, a), 400);
        let chi: Vec<Vec<Vec<f64>>> = starts.iter().map(|&s1| vec![c0.clone(), chi1(&xi, s1, &z)]).collect();
        let ratios = vec![vec![0.0, 0.0]; chi.len()];
        let estimate = trajectory_hypergradient(&chi, &ratios, GAMMA, 50.0, OUTSIDE);
        let brute = finite_difference_xi(&xi);
        assert_close(&estimate, &brute, 0.02, &format!("xi = {xi:?}"));

        // The chain rule to the ascended log-parameters, both profiles, against finite
        // differences in those coordinates.
        let log_profile = AlphaParameters::Log {
            log_xi: xi.iter().map(|x| x.ln()).collect(),
            bounds: None,
        };
        let h = 1e-4;
        let fd_log: Vec<f64> = (0..2)
            .map(|k| {
                let (mut up, mut down) = (xi.clone(), xi.clone());
                up[k] *= f64::exp(h);
                down[k] *= f64::exp(-h);
                (validation_return(&up) - validation_return(&down)) / (2.0 * h)
            })
            .collect();
        assert_close(&log_profile.log_gradient(&estimate), &fd_log, 0.02, "log profile");
        let ind = REFERENCE_IND_BOUNDS.0;
        let reference = AlphaParameters::Reference {
            log_dep: xi.iter().map(|x| x.ln() - ind).collect(),
            log_ind: ind,
        };
        let back = reference.xi();
        assert!((back[0] - xi[0]).abs() < 1e-12 && (back[1] - xi[1]).abs() < 1e-12);
        let g = reference.log_gradient(&estimate);
        let fd_ind = {
            let up: Vec<f64> = xi.iter().map(|x| x * f64::exp(h)).collect();
            let down: Vec<f64> = xi.iter().map(|x| x * f64::exp(-h)).collect();
            (validation_return(&up) - validation_return(&down)) / (2.0 * h)
        };
        assert_close(&g, &[fd_log[0], fd_log[1], fd_ind], 0.02, "reference profile");
    }
}

#[test]
fn the_importance_weighted_hypergradient_from_behaviour_trajectories_matches_too() {
    // Validation trajectories logged by the behaviour policy N(0, 1): the state s1 = a0 is
    // reweighted by pi0(a0) / mu(a0) (eq. 18, wide clip), the action at s0 takes no ratio.
    let xi = vec![1.3, 0.8];
    let z = quantiles(|x| -0.5 * x * x, 1000);
    let c0 = chi0(&xi, 20_000);
    let log_z = log_normaliser(&xi);
    let logged = quantiles(|a| -0.5 * a * a, 3000);
    let chi: Vec<Vec<Vec<f64>>> = logged.iter().map(|&s1| vec![c0.clone(), chi1(&xi, s1, &z)]).collect();
    let ratios: Vec<Vec<f64>> = logged
        .iter()
        .map(|&a0| {
            let log_mu = -0.5 * a0 * a0 - 0.5 * (2.0 * std::f64::consts::PI).ln();
            vec![log_pi0(&xi, a0) - log_z - log_mu, 0.0]
        })
        .collect();
    let estimate = trajectory_hypergradient(&chi, &ratios, GAMMA, 50.0, OUTSIDE);
    assert_close(&estimate, &finite_difference_xi(&xi), 0.03, "importance-weighted");
    // With a clip no weight reaches, where the discount goes does not matter.
    let inside = trajectory_hypergradient(&chi, &ratios, GAMMA, 50.0, INSIDE);
    for (a, b) in inside.iter().zip(&estimate) {
        assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{inside:?} vs {estimate:?}");
    }
}

#[test]
fn clipped_weights_place_the_discount_inside_or_outside_the_clip() {
    let ln = |x: f64| x.ln();
    let ratios = [ln(2.0), ln(3.0), ln(100.0), ln(0.5)];
    // Outside: gamma^t times the clipped ratio product before t.
    let w = clipped_state_weights(&ratios, 0.5, ln(10.0), OUTSIDE);
    let expected = [1.0, 2.0 * 0.5, 6.0 * 0.25, 10.0 * 0.125];
    for (a, b) in w.iter().zip(expected) {
        assert!((a - b).abs() < 1e-12, "{w:?}");
    }
    // Inside (the authors' rule): the clip takes the discounted product, sum [log r + log gamma].
    let w = clipped_state_weights(&ratios, 0.5, ln(10.0), INSIDE);
    let expected = [1.0, 1.0, 1.5, 10.0];
    for (a, b) in w.iter().zip(expected) {
        assert!((a - b).abs() < 1e-12, "{w:?}");
    }
    // Per-decision return: w_{0:t} includes step t's ratio.
    let r = clipped_is_return(
        &[vec![1.0, 1.0, 1.0]],
        &[vec![ln(2.0), ln(3.0), ln(100.0)]],
        0.5,
        ln(10.0),
        OUTSIDE,
    );
    assert!((r - (2.0 + 0.5 * 6.0 + 0.25 * 10.0)).abs() < 1e-12, "{r}");
    let r = clipped_is_return(
        &[vec![1.0, 1.0, 1.0]],
        &[vec![ln(2.0), ln(3.0), ln(100.0)]],
        0.5,
        ln(10.0),
        INSIDE,
    );
    assert!((r - (2.0 + 3.0 + 10.0)).abs() < 1e-12, "{r}");
    // A long trajectory: outside, the weights keep decaying through the discount; inside, a
    // clipped weight does not (the authors' rule).
    let long = |rule| clipped_is_return(&[vec![1.0; 3000]], &[vec![ln(10.0); 3000]], 0.99, ln(10.0), rule);
    let outside = long(OUTSIDE);
    assert!(
        (outside - 10.0 * (1.0 - 0.99f64.powi(3000)) / 0.01).abs() < 1e-6,
        "{outside}"
    );
    assert!((long(INSIDE) - 10.0 * 3000.0).abs() < 1e-6, "{}", long(INSIDE));
}

#[test]
fn single_alpha_reduces_to_minus_the_train_valid_covariance() {
    // phi = 1: chi = -Cov[Q_r, Q_v] / alpha^2 whatever the KL critic says.
    let qr = [1.0f32, 2.0, 4.0, 3.0];
    let qkl = [-0.5f32, -0.1, -0.3, -0.9];
    let qv = [0.5f32, 1.0, 3.0, 1.0];
    let alpha = 2.5;
    let chi = state_hypergradient(&[1.0], &[alpha], &qr, &qkl, &qv);
    let mean = |x: &[f32]| x.iter().map(|&v| f64::from(v)).sum::<f64>() / x.len() as f64;
    let (mr, mv) = (mean(&qr), mean(&qv));
    let cov: f64 = qr
        .iter()
        .zip(&qv)
        .map(|(&a, &b)| (f64::from(a) - mr) * (f64::from(b) - mv))
        .sum::<f64>()
        / 3.0;
    assert!(
        (chi[0] + cov / (alpha * alpha)).abs() < 1e-6,
        "{chi:?} vs {}",
        -cov / (alpha * alpha)
    );
}
