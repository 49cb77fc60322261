//! The KLAC trainer (paper §6.2 with a fixed alpha, continuous.md's recipe): a behaviour model
//! fitted by maximum likelihood alongside; a reward critic and a KL critic, each a V net with a
//! Polyak target and a bootstrapped ensemble of Q heads; pessimistic (LCB) value targets; the
//! gradient penalty on the V nets; and the actor of [`super::klac`].
//!
//! Q targets: `Q_r <- r + gamma (1 - d) V_r'(s')`, `Q_kl <- gamma (1 - d) V_kl'(s')`.
//! V targets: `V_r <- LCB_k Q_r,k(s, a_pi)`, `V_kl <- LCB_k Q_kl,k(s, a_pi) - KL(pi(s) || mu_hat(s))`.
//! Observations are used as given (standardise them first); actions are in (-1, 1).
//!
//! Not yet here: the gradient penalty on the Q heads, the valid-data critic (eq. 16) and the
//! state-dependent alpha with its hypergradient (AC-BOPAH, eq. 17-18).

use rand::Rng;

use super::adam::AdamW;
use super::behaviour_model::BehaviourModel;
use super::ensemble::{bootstrap_weights, lower_confidence_bound, Ensemble};
use super::klac::klac_actor_loss_gradient;
use super::mlp::{squared_error_gradient, Mlp, MlpTape};
use super::standard_normal;
use super::tanh_gaussian::{clamp_log_std, gaussian_kl, sample};
pub use super::transitions::Transitions;

/// Hyperparameters (continuous.md's defaults; alpha as the paper's KLAC, 1e2... scaled by the
/// caller).
#[derive(Debug, Clone, PartialEq)]
pub struct KlacConfig {
    pub hidden: usize,
    pub gamma: f32,
    pub tau: f32,
    pub learning_rate: f32,
    pub batch: usize,
    pub heads: usize,
    pub alpha: f32,
    pub lcb_kappa: f32,
    pub penalty_coefficient: f32,
    /// `L` of the penalty threshold `L sqrt(dim)`.
    pub lipschitz: f32,
}

impl Default for KlacConfig {
    fn default() -> Self {
        KlacConfig {
            hidden: 100,
            gamma: 0.99,
            tau: 0.005,
            learning_rate: 3e-4,
            batch: 64,
            heads: 5,
            alpha: 1.0,
            lcb_kappa: 1.0,
            penalty_coefficient: 0.02,
            lipschitz: 30.0,
        }
    }
}

/// Losses of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KlacLosses {
    pub behaviour_nll: f32,
    pub reward_q: f32,
    pub kl_q: f32,
    pub reward_v: f32,
    pub kl_v: f32,
    pub actor: f32,
}

/// A V net with its target and optimiser.
#[derive(Debug, Clone)]
struct ValueNet {
    net: Mlp,
    target: Mlp,
    opt: AdamW,
}

impl ValueNet {
    fn new(sizes: &[usize], lr: f32, rng: &mut impl Rng) -> ValueNet {
        let net = Mlp::new(sizes, rng);
        let mut opt = AdamW::new(net.params.len(), lr);
        opt.weight_decay = 0.0;
        ValueNet {
            target: net.clone(),
            net,
            opt,
        }
    }

    /// Regression to `y` plus the gradient penalty; returns the squared error.
    fn step(&mut self, x: &[f32], y: &[f32], coefficient: f32, threshold: f32) -> f32 {
        let b = y.len();
        let (mut tape, mut d, mut g) = (MlpTape::default(), Vec::new(), vec![0.0; self.net.params.len()]);
        let loss = squared_error_gradient(&self.net, x, y, b, &mut tape, &mut d, &mut g);
        let mut gp = vec![0.0; self.net.params.len()];
        self.net
            .gradient_penalty(x, b, coefficient, threshold, &mut tape, &mut gp);
        for (a, p) in g.iter_mut().zip(&gp) {
            *a += p;
        }
        self.opt.update(&mut self.net.params, &g);
        loss
    }

    fn polyak(&mut self, tau: f32) {
        for (t, s) in self.target.params.iter_mut().zip(&self.net.params) {
            *t = (1.0 - tau) * *t + tau * s;
        }
    }

    fn target_values(&self, x: &[f32], b: usize) -> Vec<f32> {
        self.target.forward(x, b, &mut MlpTape::default()).to_vec()
    }
}

/// The agent.
#[derive(Debug, Clone)]
pub struct Klac {
    pub config: KlacConfig,
    pub actor: Mlp,
    actor_opt: AdamW,
    pub behaviour: BehaviourModel,
    pub reward_q: Ensemble,
    pub kl_q: Ensemble,
    reward_v: ValueNet,
    kl_v: ValueNet,
}

fn rows_with(obs: &[f32], od: usize, act: &[f32], ad: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(obs.len() + act.len());
    for (o, a) in obs.chunks(od).zip(act.chunks(ad)) {
        out.extend_from_slice(o);
        out.extend_from_slice(a);
    }
    out
}

impl Klac {
    pub fn new(observation_dim: usize, action_dim: usize, config: KlacConfig, rng: &mut impl Rng) -> Klac {
        let (od, ad, h, lr) = (observation_dim, action_dim, config.hidden, config.learning_rate);
        let actor = Mlp::new(&[od, h, h, 2 * ad], rng);
        let mut actor_opt = AdamW::new(actor.params.len(), lr);
        actor_opt.weight_decay = 0.0;
        Klac {
            behaviour: BehaviourModel::new(od, ad, h, lr, rng),
            reward_q: Ensemble::new(config.heads, &[od + ad, h, h, 1], lr, rng),
            kl_q: Ensemble::new(config.heads, &[od + ad, h, h, 1], lr, rng),
            reward_v: ValueNet::new(&[od, h, h, 1], lr, rng),
            kl_v: ValueNet::new(&[od, h, h, 1], lr, rng),
            actor,
            actor_opt,
            config,
        }
    }

    /// The policy's mean action in (-1, 1).
    pub fn mean_action(&self, obs: &[f32]) -> Vec<f32> {
        let ad = self.behaviour.action_dim;
        let out = self.actor.forward(obs, 1, &mut MlpTape::default()).to_vec();
        out[..ad].iter().map(|m| m.tanh()).collect()
    }

    /// One training step on a uniformly drawn batch.
    pub fn step(&mut self, data: &Transitions, rng: &mut impl Rng) -> KlacLosses {
        let (od, ad, b) = (data.observation_dim, data.action_dim, self.config.batch);
        let c = self.config.clone();
        let mut batch = Transitions::default();
        data.sample_into(b, rng, &mut batch);
        let Transitions {
            observations: obs,
            actions: act,
            rewards: rew,
            next_observations: next,
            terminals: done,
            ..
        } = batch;
        let mut grad = Vec::new();
        let behaviour_nll = self.behaviour.train_step(&obs, &act, &mut grad);

        // Q heads on bootstrap resamples.
        let sa = rows_with(&obs, od, &act, ad);
        let (vr_next, vkl_next) = (self.reward_v.target_values(&next, b), self.kl_v.target_values(&next, b));
        let y_r: Vec<f32> = (0..b)
            .map(|i| rew[i] + c.gamma * (1.0 - done[i]) * vr_next[i])
            .collect();
        let y_kl: Vec<f32> = (0..b).map(|i| c.gamma * (1.0 - done[i]) * vkl_next[i]).collect();
        let w_r = bootstrap_weights(b, c.heads, rng);
        let w_kl = bootstrap_weights(b, c.heads, rng);
        let reward_q = self.reward_q.regression_step(&sa, &y_r, &w_r, &mut grad);
        let kl_q = self.kl_q.regression_step(&sa, &y_kl, &w_kl, &mut grad);

        // V targets at policy actions: LCB of the heads, minus the immediate KL for the KL critic.
        let eps: Vec<f32> = (0..b * ad).map(|_| standard_normal(rng)).collect();
        let out = self.actor.forward(&obs, b, &mut MlpTape::default()).to_vec();
        let mu = self.behaviour.net.forward(&obs, b, &mut MlpTape::default()).to_vec();
        let mut a_pi = Vec::with_capacity(b * ad);
        let mut kl = vec![0.0f32; b];
        for i in 0..b {
            for j in 0..ad {
                let (m, ls) = (out[i * 2 * ad + j], clamp_log_std(out[i * 2 * ad + ad + j]).0);
                a_pi.push(sample(m, ls, eps[i * ad + j]).action);
                let (mb, lsb) = (mu[i * 2 * ad + j], clamp_log_std(mu[i * 2 * ad + ad + j]).0);
                kl[i] += gaussian_kl(f64::from(m), f64::from(ls), f64::from(mb), f64::from(lsb)) as f32;
            }
        }
        let sa_pi = rows_with(&obs, od, &a_pi, ad);
        let lcb_r = lower_confidence_bound(&self.reward_q.predict(&sa_pi, b), c.heads, c.lcb_kappa);
        let lcb_kl = lower_confidence_bound(&self.kl_q.predict(&sa_pi, b), c.heads, c.lcb_kappa);
        let y_vkl: Vec<f32> = lcb_kl.iter().zip(&kl).map(|(q, k)| q - k).collect();
        let threshold = c.lipschitz * (od as f32).sqrt();
        let reward_v = self.reward_v.step(&obs, &lcb_r, c.penalty_coefficient, threshold);
        let kl_v = self.kl_v.step(&obs, &y_vkl, c.penalty_coefficient, threshold);

        // Actor.
        let eps: Vec<f32> = (0..b * ad).map(|_| standard_normal(rng)).collect();
        let actor = klac_actor_loss_gradient(
            &self.actor,
            &self.behaviour,
            &self.reward_q,
            &self.kl_q,
            c.alpha,
            &obs,
            &eps,
            &mut grad,
        );
        self.actor_opt.update(&mut self.actor.params, &grad);

        self.reward_v.polyak(c.tau);
        self.kl_v.polyak(c.tau);
        KlacLosses {
            behaviour_nll,
            reward_q,
            kl_q,
            reward_v,
            kl_v,
            actor,
        }
    }
}
