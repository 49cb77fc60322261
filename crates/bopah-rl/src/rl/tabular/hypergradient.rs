//! The exact hypergradient of Theorem 5.1: `d rho_valid(pi*_psi) / d psi`, where `pi*_psi`
//! solves the KL-regularised train MDP (eq. 8) and `rho_valid` is its unregularised value in the
//! validation model (eq. 9–10).
//!
//! Differentiating the fixed point gives, per parameter `d` (the reference's forward mode):
//!
//! * `R_dQ[d](s,a) = E[d,s] log mu(a|s) + gamma sum_s' P(s'|s,a) E[d,s'] H(s')`, with `H` the
//!   entropy of `pi(.|s)` and `E[d,s] = d alpha(s) / d psi_d`;
//! * `dQ[d] = R_dQ[d] + gamma P (I - gamma P_pi)^-1 (sum_a pi R_dQ[d])`;
//! * `beta[d] = (alpha dQ[d] - E[d,.] Q_reg) / alpha^2`, `dpi[d] = pi (beta[d] - E_pi beta[d])`;
//! * `g[d] = e_s0^T (I - gamma P_val,pi)^-1 sum_a dpi[d] Q_val`.
//!
//! [`hypergradient`] computes the same numbers in reverse (adjoint) mode: one transposed solve in
//! the validation model for the discounted visitation `w`, one transposed solve in the train model
//! for the adjoint `lambda`, and then `g = E G` with a per-state gradient `G(s)`. Its cost is a few
//! linear solves whatever `D` is. [`hypergradient_forward`] keeps the forward form for tests.

use super::alpha::AlphaParameterisation;
use super::behaviour::BehaviourPolicy;
use super::evaluation::evaluate;
use super::kl_policy_iteration::KlRegularisedSolution;
use super::mdp::FiniteMdp;

/// Which formula to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HypergradientForm {
    /// Theorem 5.1 exactly.
    Exact,
    /// The reference code's numerics: `alpha^2 + 1e-10` in the denominator of `beta`, and the
    /// validation reward damped by `pi / (pi + 1e-10)`. Needed to follow the reference's
    /// optimisation path, which is sensitive to tiny differences.
    ReferenceCode,
}

impl HypergradientForm {
    fn fudges(self) -> (f64, f64) {
        match self {
            HypergradientForm::Exact => (0.0, 0.0),
            HypergradientForm::ReferenceCode => (1e-10, 1e-10),
        }
    }
}

/// Solutions of the last call's three linear systems (`V_val`, `w`, `lambda`), used as starting
/// points by the iterative solver on large models; direct solves ignore them.
#[derive(Debug, Clone, Default)]
pub struct AdjointWarmStart {
    v_val: Option<Vec<f64>>,
    w: Option<Vec<f64>>,
    lambda: Option<Vec<f64>>,
}

/// How to compute the hypergradient.
#[derive(Debug)]
pub struct HypergradientOptions<'a> {
    pub form: HypergradientForm,
    pub warm: Option<&'a mut AdjointWarmStart>,
}

/// The validation value of the train solution and its gradient.
#[derive(Debug, Clone)]
pub struct Hypergradient {
    /// `rho_valid(pi*) = V_val(s0)`.
    pub valid_value: f64,
    /// `d rho_valid / d alpha(s)` for every state.
    pub per_state: Vec<f64>,
    /// `d rho_valid / d psi_d`.
    pub per_parameter: Vec<f64>,
}

/// Reverse-mode hypergradient (see module docs), exact form.
pub fn hypergradient(
    train: &FiniteMdp,
    valid: &FiniteMdp,
    behaviour: &BehaviourPolicy,
    parameterisation: &AlphaParameterisation,
    alpha: &[f64],
    solution: &KlRegularisedSolution,
) -> Hypergradient {
    let options = HypergradientOptions {
        form: HypergradientForm::Exact,
        warm: None,
    };
    hypergradient_with(train, valid, behaviour, parameterisation, alpha, solution, options)
}

/// Reverse-mode hypergradient in the given form.
pub fn hypergradient_with(
    train: &FiniteMdp,
    valid: &FiniteMdp,
    behaviour: &BehaviourPolicy,
    parameterisation: &AlphaParameterisation,
    alpha: &[f64],
    solution: &KlRegularisedSolution,
    options: HypergradientOptions,
) -> Hypergradient {
    let (eps_pi, eps_alpha2) = options.form.fudges();
    let mut scratch = AdjointWarmStart::default();
    let warm = options.warm.unwrap_or(&mut scratch);
    let (ns, na) = (train.states, train.actions);
    let pi = &solution.policy;
    let valid_system = super::evaluation::policy_system(valid, pi);
    let mut v_val = super::evaluation::policy_reward(na, pi, &valid.reward);
    valid_system.solve_from(&mut v_val, warm.v_val.as_deref());
    let q_val = valid.backup(&valid.reward, &v_val);
    let valid_value = v_val[valid.initial_state];

    // w = (I - gamma P_val,pi)^-T e_s0: discounted visits from s0 in the validation model.
    let mut w = vec![0.0; ns];
    w[valid.initial_state] = 1.0;
    valid_system.solve_transpose_from(&mut w, warm.w.as_deref());

    // u(s,a) = w(s) pi(a|s) (Q_val(s,a) - V_val(s));  u_tilde = u / alpha.
    let mut u = vec![0.0; ns * na];
    let mut u_tilde = vec![0.0; ns * na];
    let mut denominator = vec![0.0; ns];
    for s in 0..ns {
        if alpha[s] <= 0.0 || w[s] == 0.0 {
            continue;
        }
        denominator[s] = alpha[s] * alpha[s] + eps_alpha2;
        let damped = |k: usize| {
            if eps_pi > 0.0 {
                q_val[k] * pi[k] / (pi[k] + eps_pi)
            } else {
                q_val[k]
            }
        };
        let mean: f64 = (0..na).map(|a| pi[s * na + a] * damped(s * na + a)).sum();
        for a in 0..na {
            let k = s * na + a;
            u[k] = w[s] * pi[k] * (damped(k) - mean);
            u_tilde[k] = u[k] * alpha[s] / denominator[s];
        }
    }
    // lambda = (I - gamma P_train,pi)^-T gamma P_train^T u_tilde.
    let mut lambda = vec![0.0; ns];
    train.pull_back(&u_tilde, &mut lambda);
    lambda.iter_mut().for_each(|x| *x *= train.gamma);
    solution
        .system
        .solve_transpose_from(&mut lambda, warm.lambda.as_deref());

    // m = u_tilde + lambda pi;  G(s) = sum_a m log mu + H(s) (gamma P^T m)(s) - sum_a u Q_reg / alpha^2.
    let mut m = vec![0.0; ns * na];
    for s in 0..ns {
        for a in 0..na {
            let k = s * na + a;
            m[k] = u_tilde[k] + lambda[s] * pi[k];
        }
    }
    let mut pulled = vec![0.0; ns];
    train.pull_back(&m, &mut pulled);
    let h = &solution.entropy;
    let mut per_state = vec![0.0; ns];
    for s in 0..ns {
        let mut g = train.gamma * h[s] * pulled[s];
        for a in 0..na {
            let k = s * na + a;
            if m[k] != 0.0 {
                g += m[k] * behaviour.log_probs()[k];
            }
        }
        if denominator[s] > 0.0 {
            let a2 = denominator[s];
            for a in 0..na {
                let k = s * na + a;
                g -= u[k] * solution.q_reg[k] / a2;
            }
        }
        per_state[s] = g;
    }
    warm.v_val = Some(v_val);
    warm.w = Some(w);
    warm.lambda = Some(lambda);
    let per_parameter = parameterisation.chain(&per_state);
    Hypergradient {
        valid_value,
        per_state,
        per_parameter,
    }
}

/// Forward-mode hypergradient, one pair of linear solves per parameter (the reference's form).
pub fn hypergradient_forward(
    train: &FiniteMdp,
    valid: &FiniteMdp,
    behaviour: &BehaviourPolicy,
    parameterisation: &AlphaParameterisation,
    alpha: &[f64],
    solution: &KlRegularisedSolution,
) -> Vec<f64> {
    let (ns, na) = (train.states, train.actions);
    let pi = &solution.policy;
    let (_, q_val) = evaluate(valid, pi);
    let valid_system = super::evaluation::policy_system(valid, pi);
    let h = &solution.entropy;
    (0..parameterisation.dof())
        .map(|d| {
            let e = parameterisation.jacobian_row(d);
            let eh: Vec<f64> = (0..ns).map(|s| e[s] * h[s]).collect();
            let mut r_dq = vec![0.0; ns * na];
            for s in 0..ns {
                for a in 0..na {
                    let k = s * na + a;
                    r_dq[k] = e[s] * behaviour.log_probs()[k] + train.gamma * train.expected_next(s, a, &eh);
                }
            }
            let mut z = super::evaluation::policy_reward(na, pi, &r_dq);
            solution.system.solve(&mut z);
            let dq = train.backup(&r_dq, &z);
            let mut r_dv = vec![0.0; ns];
            for s in 0..ns {
                if alpha[s] <= 0.0 {
                    continue;
                }
                let beta: Vec<f64> = (0..na)
                    .map(|a| {
                        let k = s * na + a;
                        (dq[k] * alpha[s] - e[s] * solution.q_reg[k]) / (alpha[s] * alpha[s])
                    })
                    .collect();
                let mean: f64 = (0..na).map(|a| pi[s * na + a] * beta[a]).sum();
                r_dv[s] = (0..na)
                    .map(|a| pi[s * na + a] * (beta[a] - mean) * q_val[s * na + a])
                    .sum();
            }
            valid_system.solve(&mut r_dv);
            r_dv[valid.initial_state]
        })
        .collect()
}
