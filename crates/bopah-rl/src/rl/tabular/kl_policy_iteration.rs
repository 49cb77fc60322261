//! KL-regularised policy evaluation and policy iteration with a state-dependent `alpha(s)`
//! (paper §4.1, eq. 4–5, Lemmas 4.1–4.2, Theorem 4.2).
//!
//! The regularised MDP has reward `R(s, a) + alpha(s) log mu(a|s)` and an entropy bonus of
//! temperature `alpha(s)`, so that its optimum is `pi ∝ mu exp(Q_tilde / alpha)`. In the
//! representation used here `Q_reg(s, a) = R(s, a) + alpha(s) log mu(a|s) + gamma E[V_reg(s')]`
//! and `pi = softmax(Q_reg / alpha)`. A state with `alpha(s) = 0` is unregularised: its policy is
//! greedy in `Q_reg`, split evenly over exact ties (as the reference code's softmax does).

use std::borrow::Cow;

use super::behaviour::BehaviourPolicy;
use super::evaluation::{policy_reward, policy_system};
use super::mdp::{max_abs_diff, uniform_policy, FiniteMdp};
use crate::rl::linalg::PolicySystem;

/// Smallest probability used inside a logarithm (keeps `log 0` finite).
pub const LOG_FLOOR: f64 = f64::MIN_POSITIVE;

/// Default stopping tolerance of policy iteration: `max |pi - pi_new| < 1e-8` (reference code).
pub const POLICY_TOLERANCE: f64 = 1e-8;

#[inline]
pub fn safe_ln(p: f64) -> f64 {
    p.max(LOG_FLOOR).ln()
}

/// The fixed point of KL-regularised policy iteration with everything the hypergradient reuses.
#[derive(Debug, Clone)]
pub struct KlRegularisedSolution {
    pub policy: Vec<f64>,
    /// `V_reg(s)`: regularised value of `policy`.
    pub v_reg: Vec<f64>,
    /// `Q_reg(s, a)` as defined in the module docs.
    pub q_reg: Vec<f64>,
    /// `H(pi(.|s))` for every state.
    pub entropy: Vec<f64>,
    /// `I - gamma P_pi` of the train model, factored for `policy`.
    pub system: PolicySystem,
    pub iterations: usize,
}

/// `R(s, a) + alpha(s) log mu(a|s)`.
pub fn regularised_reward(mdp: &FiniteMdp, behaviour: &BehaviourPolicy, alpha: &[f64]) -> Vec<f64> {
    let log_mu = behaviour.log_probs();
    let na = mdp.actions;
    (0..mdp.states * na)
        .map(|k| {
            let al = alpha[k / na];
            mdp.reward[k] + if al != 0.0 { al * log_mu[k] } else { 0.0 }
        })
        .collect()
}

/// `H(pi(.|s)) = -sum_a pi log pi` for every state.
pub fn policy_entropy(actions: usize, pi: &[f64]) -> Vec<f64> {
    pi.chunks(actions)
        .map(|p| p.iter().filter(|&&x| x > 0.0).map(|&x| -x * x.ln()).sum())
        .collect()
}

/// KL-regularised policy evaluation (eq. 4): solve for `V_reg`, `Q_reg` of a fixed policy whose
/// per-state entropy is `entropy`.
pub fn kl_regularised_evaluation(
    mdp: &FiniteMdp,
    reg_reward: &[f64],
    alpha: &[f64],
    pi: &[f64],
    entropy: &[f64],
    values_guess: Option<&[f64]>,
) -> (Vec<f64>, Vec<f64>, PolicySystem) {
    let system = policy_system(mdp, pi);
    let (v, q) = evaluate_on(mdp, &system, reg_reward, alpha, pi, entropy, values_guess);
    (v, q, system)
}

/// [`kl_regularised_evaluation`] with `I - gamma P_pi` already factored.
fn evaluate_on(
    mdp: &FiniteMdp,
    system: &PolicySystem,
    reg_reward: &[f64],
    alpha: &[f64],
    pi: &[f64],
    entropy: &[f64],
    values_guess: Option<&[f64]>,
) -> (Vec<f64>, Vec<f64>) {
    let na = mdp.actions;
    let mut v = policy_reward(na, pi, reg_reward);
    for (s, vs) in v.iter_mut().enumerate() {
        if alpha[s] != 0.0 {
            *vs += alpha[s] * entropy[s];
        }
    }
    system.solve_from(&mut v, values_guess);
    let q = mdp.backup(reg_reward, &v);
    (v, q)
}

/// Where KL-regularised policy iteration starts.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// The uniform policy.
    Uniform,
    /// A previous solution on this same MDP (e.g. at another alpha): its policy is the start,
    /// and since the first evaluation is of that policy, its factorisation of `I - gamma P_pi`
    /// is reused as it is (only the reward changed).
    SameModel(&'a KlRegularisedSolution),
    /// A policy from elsewhere (e.g. another model), with values to seed iterative solvers.
    Policy(&'a [f64], Option<&'a [f64]>),
}

/// KL-regularised policy improvement (eq. 5), written into `out`, with the new policy's
/// entropy per state in `entropy` (from the log-partition function: one logarithm per state).
pub fn kl_regularised_improvement(actions: usize, alpha: &[f64], q_reg: &[f64], out: &mut [f64], entropy: &mut [f64]) {
    for (s, (q, p)) in q_reg.chunks(actions).zip(out.chunks_mut(actions)).enumerate() {
        let max = q.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let al = alpha[s];
        if al > 0.0 {
            let mut z = 0.0;
            for (pa, &qa) in p.iter_mut().zip(q) {
                *pa = ((qa - max) / al).exp();
                z += *pa;
            }
            // log pi = (q - max) / alpha - log z, so H = log z - sum_a pi (q - max) / alpha.
            let mut mean_logit = 0.0;
            for (pa, &qa) in p.iter_mut().zip(q) {
                *pa /= z;
                mean_logit += *pa * (qa - max) / al;
            }
            entropy[s] = z.ln() - mean_logit;
        } else {
            let ties = q.iter().filter(|&&x| x == max).count() as f64;
            for (pa, &qa) in p.iter_mut().zip(q) {
                *pa = if qa == max { 1.0 / ties } else { 0.0 };
            }
            entropy[s] = ties.ln();
        }
    }
}

/// KL-regularised policy iteration from a previous solution's policy (uniform if `None`) until
/// `max |pi - pi_new| < tolerance`; returns the last evaluated policy with its values. The
/// previous values only seed the iterative solver on large models; the fixed point does not
/// depend on the start.
pub fn kl_regularised_policy_iteration(
    mdp: &FiniteMdp,
    behaviour: &BehaviourPolicy,
    alpha: &[f64],
    start: Start,
    tolerance: f64,
) -> KlRegularisedSolution {
    let reg_reward = regularised_reward(mdp, behaviour, alpha);
    let (mut pi, mut guess, mut reuse) = match start {
        Start::Uniform => (uniform_policy(mdp.states, mdp.actions), None, None),
        Start::SameModel(s) => {
            debug_assert_eq!(s.policy.len(), mdp.states * mdp.actions);
            (s.policy.clone(), Some(s.v_reg.clone()), Some(&s.system))
        }
        Start::Policy(p, v) => (p.to_vec(), v.map(<[f64]>::to_vec), None),
    };
    let mut entropy = match start {
        Start::SameModel(s) => s.entropy.clone(),
        _ => policy_entropy(mdp.actions, &pi),
    };
    let mut pi_new = vec![0.0; pi.len()];
    let mut entropy_new = vec![0.0; mdp.states];
    let mut iterations = 0;
    loop {
        iterations += 1;
        let system = match reuse.take() {
            Some(previous) => Cow::Borrowed(previous),
            None => Cow::Owned(policy_system(mdp, &pi)),
        };
        let (v, q) = evaluate_on(mdp, &system, &reg_reward, alpha, &pi, &entropy, guess.as_deref());
        kl_regularised_improvement(mdp.actions, alpha, &q, &mut pi_new, &mut entropy_new);
        if max_abs_diff(&pi, &pi_new) < tolerance || iterations >= 10_000 {
            return KlRegularisedSolution {
                policy: pi,
                v_reg: v,
                q_reg: q,
                entropy,
                system: system.into_owned(),
                iterations,
            };
        }
        std::mem::swap(&mut pi, &mut pi_new);
        std::mem::swap(&mut entropy, &mut entropy_new);
        guess = Some(v);
    }
}
