//! BCQ, batch-constrained Q-learning (Fujimoto et al. 2019), a baseline of the paper's §7.2:
//! a VAE generative model `G(s)` of the logged actions (the [`VaeBc`] of VAE-BC), a
//! perturbation network `xi(s, a) = Phi tanh(f(s, a))` with `Phi = 0.05` (actions are in units
//! of `max_action`), and two Q heads regressed to the soft clipped double-Q target of
//! [`super::q_critics`] over 10 candidates `clip(a_j + xi'(s', a_j), -1, 1)`, `a_j = G(s', z_j)`.
//! The perturbation network maximises `Q_1(s, clip(a + xi(s, a), -1, 1))` at generated actions
//! `a = G(s, z)`; the policy acts by the best of 10 such candidates ranked by `Q_1`.
//!
//! The authors' code ignores its perturbation argument; here `Phi` is applied.

use rand::Rng;

use super::concat_rows;
use super::mlp::{polyak, Mlp, MlpTape};
use super::q_critics::{
    head_action_gradient, max_over_candidates, ConstrainedBaselineConfig, QCritics, CLIPPED_DOUBLE_Q_LAMBDA,
};
use super::transitions::Transitions;
use super::vae::{decode_pre_tanh, latent_sample, VaeBc};
use crate::rl::adam::Adam;

/// BCQ's hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct BcqConfig {
    pub shared: ConstrainedBaselineConfig,
    /// The perturbation's bound `Phi`, in units of `max_action`.
    pub phi: f32,
}

impl Default for BcqConfig {
    /// BCQ's own Adam rate, 1e-3.
    fn default() -> Self {
        BcqConfig {
            shared: ConstrainedBaselineConfig {
                learning_rate: 1e-3,
                ..ConstrainedBaselineConfig::default()
            },
            phi: 0.05,
        }
    }
}

/// One step's losses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BcqLosses {
    pub reconstruction: f32,
    pub critic: f32,
    pub actor: f32,
}

/// The trainer.
#[derive(Debug, Clone)]
pub struct Bcq {
    pub config: BcqConfig,
    pub observation_dim: usize,
    pub action_dim: usize,
    pub vae: VaeBc,
    /// `[s, a] -> f (A)`; the perturbation is `Phi tanh(f)`.
    pub perturbation: Mlp,
    pub perturbation_target: Mlp,
    pub(crate) perturbation_opt: Adam<f32>,
    pub critics: QCritics,
    batch: Transitions,
}

/// `clip(a + Phi tanh(f(s, a)), -1, 1)` at `[s, a]` rows, with the raw outputs `f`.
pub fn perturbed_actions(net: &Mlp, sa: &[f32], rows: usize, ad: usize, phi: f32) -> (Vec<f32>, Vec<f32>) {
    let od = sa.len() / rows - ad;
    let raw = net.predict(sa, rows);
    let actions = (0..rows * ad)
        .map(|i| (sa[(i / ad) * (od + ad) + od + i % ad] + phi * raw[i].tanh()).clamp(-1.0, 1.0))
        .collect();
    (actions, raw)
}

/// The perturbation network's loss `-mean_b Q_1(s_b, clip(a_b + Phi tanh(f(s_b, a_b)), -1, 1))`
/// at generated actions `a_b`, and its gradient with respect to the network's parameters.
pub fn perturbation_loss_gradient(
    net: &Mlp,
    critic: &Mlp,
    obs: &[f32],
    generated: &[f32],
    phi: f32,
    grad: &mut Vec<f32>,
) -> f32 {
    // The network takes `[s, a]` rows: `sizes[0] = od + ad`.
    let rows = (obs.len() + generated.len()) / net.sizes[0];
    let (od, ad) = (obs.len() / rows, generated.len() / rows);
    let mut sa = Vec::with_capacity(rows * (od + ad));
    concat_rows(&mut sa, obs, od, generated, ad);
    let mut tape = MlpTape::default();
    let raw = net.forward(&sa, rows, &mut tape).to_vec();
    let mut moved = Vec::with_capacity(rows * ad);
    let mut inside = Vec::with_capacity(rows * ad);
    for (i, f) in raw.iter().enumerate() {
        let a = generated[i] + phi * f.tanh();
        inside.push(a.abs() < 1.0);
        moved.push(a.clamp(-1.0, 1.0));
    }
    let mut q_in = Vec::with_capacity(rows * (od + ad));
    concat_rows(&mut q_in, obs, od, &moved, ad);
    let (q, dq_da) = head_action_gradient(critic, &q_in, rows, od, ad);
    let n = rows as f32;
    let d_out: Vec<f32> = (0..rows * ad)
        .map(|i| {
            if inside[i] {
                let t = raw[i].tanh();
                -dq_da[i] * phi * (1.0 - t * t) / n
            } else {
                0.0
            }
        })
        .collect();
    grad.resize(net.params.len(), 0.0);
    net.backward(&mut tape, &d_out, grad, false);
    -q.iter().sum::<f32>() / n
}

impl Bcq {
    pub fn new(observation_dim: usize, action_dim: usize, config: BcqConfig, rng: &mut impl Rng) -> Bcq {
        let (od, ad, c) = (observation_dim, action_dim, &config.shared);
        let vae = VaeBc::new(od, ad, c.vae_hidden, c.learning_rate, rng);
        let perturbation = Mlp::new(&[od + ad, c.hidden, c.hidden, ad], rng);
        let critics = QCritics::new(c.heads, od, ad, c.hidden, c.learning_rate, rng);
        Bcq {
            perturbation_opt: Adam::new(perturbation.params.len(), c.learning_rate),
            perturbation_target: perturbation.clone(),
            perturbation,
            critics,
            vae,
            observation_dim: od,
            action_dim: ad,
            config,
            batch: Transitions::default(),
        }
    }

    /// `candidates` generated-and-perturbed actions per observation row (`rows x candidates`
    /// rows of `[s, a]`, observations repeated), using the target perturbation if `target`.
    fn candidate_rows(&self, obs: &[f32], target: bool, rng: &mut impl Rng) -> Vec<f32> {
        let (od, ad, n) = (self.observation_dim, self.action_dim, self.config.shared.candidates);
        let rows = obs.len() / od * n;
        let repeated: Vec<f32> = obs.chunks(od).flat_map(|o| o.repeat(n)).collect();
        let z = latent_sample(rows * self.vae.latent_dim, rng);
        let generated: Vec<f32> = decode_pre_tanh(&self.vae.decoder, &repeated, &z, rows)
            .iter()
            .map(|u| u.tanh())
            .collect();
        let mut sa = Vec::with_capacity(rows * (od + ad));
        concat_rows(&mut sa, &repeated, od, &generated, ad);
        let net = if target {
            &self.perturbation_target
        } else {
            &self.perturbation
        };
        let (moved, _) = perturbed_actions(net, &sa, rows, ad, self.config.phi);
        concat_rows(&mut sa, &repeated, od, &moved, ad);
        sa
    }

    /// One training step on a batch drawn from `data`: the VAE, both critics, the
    /// perturbation network, then the Polyak targets.
    pub fn step(&mut self, data: &Transitions, rng: &mut impl Rng) -> BcqLosses {
        let (od, ad, n) = (self.observation_dim, self.action_dim, self.config.shared.candidates);
        let mut batch = std::mem::take(&mut self.batch);
        data.sample_into(self.config.shared.batch, rng, &mut batch);
        let b = batch.rewards.len();
        let vae = self.vae.train_step(&batch.observations, &batch.actions, rng);
        let next = self.candidate_rows(&batch.next_observations, true, rng);
        let values = self.critics.soft_clipped_target(&next, b * n, CLIPPED_DOUBLE_Q_LAMBDA);
        let best = max_over_candidates(&values, n);
        let y: Vec<f32> = (0..b)
            .map(|i| batch.rewards[i] + self.config.shared.gamma * (1.0 - batch.terminals[i]) * best[i])
            .collect();
        let mut sa = Vec::with_capacity(b * (od + ad));
        concat_rows(&mut sa, &batch.observations, od, &batch.actions, ad);
        let ones = vec![1.0f32; b * self.critics.q.len()];
        let mut grad = Vec::new();
        let critic = self.critics.q.regression_step(&sa, &y, &ones);
        let z = latent_sample(b * self.vae.latent_dim, rng);
        let generated: Vec<f32> = decode_pre_tanh(&self.vae.decoder, &batch.observations, &z, b)
            .iter()
            .map(|u| u.tanh())
            .collect();
        let actor = perturbation_loss_gradient(
            &self.perturbation,
            &self.critics.q.heads[0],
            &batch.observations,
            &generated,
            self.config.phi,
            &mut grad,
        );
        self.perturbation_opt.descend(&mut self.perturbation.params, &grad);
        self.critics.polyak(self.config.shared.tau);
        polyak(
            &mut self.perturbation_target,
            &self.perturbation,
            self.config.shared.tau,
        );
        self.batch = batch;
        BcqLosses {
            reconstruction: vae.reconstruction,
            critic,
            actor,
        }
    }
}
