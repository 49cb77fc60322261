//! The actor objective of KLAC and AC-BOPAH (paper §6.2, `J(omega)`): the policy maximises the
//! reward critic plus `xi` dotted with the vector KL critic (eq. 14), minus `alpha(s)` times the
//! immediate KL to the behaviour model,
//!
//! `J = mean_b [alpha(s_b) KL(pi(s_b) || mu_hat(s_b)) - xi . mean_k Q_kl,k(s_b, a_b)
//!             - mean_k Q_r,k(s_b, a_b)]`, `a_b = tanh(m + exp(ls) eps_b)`,
//!
//! with the ensembles' mean (the LCB is for value targets), and its exact gradient: the KL of
//! the pre-tanh Gaussians in closed form and the critics' action gradients through the
//! reparameterisation. KLAC is the case of one KL output, `xi = [alpha]`, `alpha(s) = alpha`.

use super::behaviour_model::BehaviourModel;
use super::ensemble::Ensemble;
use super::mlp::{Mlp, MlpTape};
use super::tanh_gaussian::{clamp_log_std, gaussian_kl, sample};
use crate::rl::fold_map::{FoldMap, Sequential};

/// Mean over heads of `direction . Q_k` and of its action gradient at `[obs, act]` rows
/// (`direction` has one weight per critic output), the heads run by `map` and summed in head
/// order.
fn ensemble_action_gradient(
    map: &impl FoldMap,
    ens: &Ensemble,
    direction: &[f32],
    sa: &[f32],
    batch: usize,
    od: usize,
    ad: usize,
) -> (Vec<f32>, Vec<f32>) {
    let d_out: Vec<f32> = (0..batch).flat_map(|_| direction.iter().copied()).collect();
    let mut heads: Vec<&Mlp> = ens.heads.iter().collect();
    let per_head = map.map(&mut heads, &|head| {
        let mut tape = MlpTape::default();
        let q = head.forward(sa, batch, &mut tape).to_vec();
        head.input_gradient(&mut tape, &d_out);
        (q, tape.input_grad)
    });
    let mut value = vec![0.0f32; batch];
    let mut grad_a = vec![0.0f32; batch * ad];
    let k_n = ens.heads.len() as f32;
    for (q, input_grad) in &per_head {
        for (b, row) in q.chunks(direction.len()).enumerate() {
            value[b] += row.iter().zip(direction).map(|(q, w)| q * w).sum::<f32>() / k_n;
        }
        for b in 0..batch {
            for j in 0..ad {
                grad_a[b * ad + j] += input_grad[b * (od + ad) + od + j] / k_n;
            }
        }
    }
    (value, grad_a)
}

/// KLAC's loss: [`kl_regularised_actor_loss_gradient`] with one KL output and a global alpha.
#[allow(clippy::too_many_arguments)]
pub fn klac_actor_loss_gradient(
    actor: &Mlp,
    behaviour: &BehaviourModel,
    reward_critic: &Ensemble,
    kl_critic: &Ensemble,
    alpha: f32,
    obs: &[f32],
    eps: &[f32],
    grad: &mut Vec<f32>,
) -> f32 {
    let alphas = vec![alpha; obs.len() / behaviour.observation_dim];
    kl_regularised_actor_loss_gradient(
        actor,
        behaviour,
        reward_critic,
        kl_critic,
        &[alpha],
        &alphas,
        obs,
        eps,
        grad,
    )
}

/// The actor loss for noise `eps` (`batch x A`), `xi` (one weight per KL-critic output) and
/// `alpha[b] = xi . phi(s_b)`, and its gradient with respect to the actor's parameters (into
/// `grad`). `actor` outputs `[means (A), raw log stds (A)]`.
#[allow(clippy::too_many_arguments)]
pub fn kl_regularised_actor_loss_gradient(
    actor: &Mlp,
    behaviour: &BehaviourModel,
    reward_critic: &Ensemble,
    kl_critic: &Ensemble,
    xi: &[f32],
    alpha: &[f32],
    obs: &[f32],
    eps: &[f32],
    grad: &mut Vec<f32>,
) -> f32 {
    kl_regularised_actor_loss_gradient_with(
        &Sequential,
        actor,
        behaviour,
        reward_critic,
        kl_critic,
        xi,
        alpha,
        obs,
        eps,
        grad,
    )
}

/// [`kl_regularised_actor_loss_gradient`] with the critics' heads run by `map`.
#[allow(clippy::too_many_arguments)]
pub fn kl_regularised_actor_loss_gradient_with(
    map: &impl FoldMap,
    actor: &Mlp,
    behaviour: &BehaviourModel,
    reward_critic: &Ensemble,
    kl_critic: &Ensemble,
    xi: &[f32],
    alpha: &[f32],
    obs: &[f32],
    eps: &[f32],
    grad: &mut Vec<f32>,
) -> f32 {
    let (od, ad) = (behaviour.observation_dim, behaviour.action_dim);
    let batch = obs.len() / od;
    assert_eq!(alpha.len(), batch, "one alpha per state");
    assert_eq!(xi.len(), kl_critic.outputs, "one xi per KL-critic output");
    let mut tape = MlpTape::default();
    let out = actor.forward(obs, batch, &mut tape).to_vec();
    let mut btape = MlpTape::default();
    let mu = behaviour.net.forward(obs, batch, &mut btape).to_vec();
    let mut sa = Vec::with_capacity(batch * (od + ad));
    let mut samples = Vec::with_capacity(batch * ad);
    for b in 0..batch {
        sa.extend_from_slice(&obs[b * od..(b + 1) * od]);
        for j in 0..ad {
            let (ls, passes) = clamp_log_std(out[b * 2 * ad + ad + j]);
            let s = sample(out[b * 2 * ad + j], ls, eps[b * ad + j]);
            sa.push(s.action);
            samples.push((s, ls, passes));
        }
    }
    let (qr, dqr) = ensemble_action_gradient(map, reward_critic, &[1.0], &sa, batch, od, ad);
    let (qkl, dqkl) = ensemble_action_gradient(map, kl_critic, xi, &sa, batch, od, ad);
    let n = batch as f32;
    let mut loss = 0.0f32;
    let mut d_out = vec![0.0f32; batch * 2 * ad];
    for b in 0..batch {
        let mut kl = 0.0f64;
        let a_b = alpha[b];
        for j in 0..ad {
            let (s, ls, passes) = samples[b * ad + j];
            let m = out[b * 2 * ad + j];
            let (mb, lsb) = (mu[b * 2 * ad + j], clamp_log_std(mu[b * 2 * ad + ad + j]).0);
            kl += gaussian_kl(f64::from(m), f64::from(ls), f64::from(mb), f64::from(lsb));
            let (v1, v2) = ((2.0 * ls).exp(), (2.0 * lsb).exp());
            // d KL / d m = (m - m_b) / v_b; d KL / d ls = -1 + v / v_b.
            let (dkl_dm, dkl_dls) = ((m - mb) / v2, -1.0 + v1 / v2);
            let dq_da = dqkl[b * ad + j] + dqr[b * ad + j];
            d_out[b * 2 * ad + j] = (a_b * dkl_dm - dq_da * s.da_dmean) / n;
            if passes {
                d_out[b * 2 * ad + ad + j] = (a_b * dkl_dls - dq_da * s.da_dlogstd) / n;
            }
        }
        loss += (a_b * kl as f32 - qkl[b] - qr[b]) / n;
    }
    grad.resize(actor.params.len(), 0.0);
    actor.backward(&mut tape, &d_out, grad, false);
    loss
}
