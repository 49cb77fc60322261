//! The AC-BOPAH trainer (paper §6, Algorithm "AC-BOPAH"; the authors' recipe), of which KLAC
//! is the case with fixed `xi`.
//!
//! Inner problem, every step (§6.2): a behaviour model fitted by maximum likelihood; three
//! critics, each a V net with a Polyak target and a bootstrapped ensemble of Q heads with
//! pessimistic (LCB) value targets and the gradient penalty on V and on the Q heads:
//!
//! - the reward critic on train data: `Q_r <- r + gamma (1 - d) V_r'(s')`,
//!   `V_r <- LCB_k Q_r,k(s, a_pi)`;
//! - the vector KL critic on train data (eq. 14; `|xi|` outputs, hidden `100 sqrt |xi|`):
//!   `Q_kl <- gamma (1 - d) V_kl'(s')`, `V_kl <- LCB_k Q_kl,k(s, a_pi) - phi(s) KL(s)`;
//! - the valid critic on validation data (eq. 16), as the reward critic (only when `xi` is
//!   learned: it exists for the hypergradient), optionally conservative off the validation data
//!   ([`AcBopahConfig::valid_conservatism`], not in the paper);
//!
//! and the actor of [`super::klac`] with `alpha(s) = xi . phi(s)` (eq. 13).
//!
//! Outer problem, every `H_f` steps after a warm-up (§6.3): the hypergradient of
//! [`super::hypergradient`] over validation trajectories, with the LCB of each critic at
//! actions sampled from the policy, and one Adam ascent step on the log-parameters of
//! [`super::alpha`]. Observations are used as given (standardise them first); actions are in
//! (-1, 1).

use std::ops::ControlFlow;

use rand::seq::index::sample as sample_indices;
use rand::Rng;

use super::alpha::{alpha_at, AlphaAscent, AlphaParameters};
use super::behaviour_model::BehaviourModel;
use super::ensemble::{vector_lower_confidence_bound, Ensemble};
use super::features::RbfFeatures;
use super::hypergradient::{clipped_is_return, clipped_state_weights, state_hypergradient, ImportanceWeights};
use super::klac::kl_regularised_actor_loss_gradient_with;
use super::mlp::{polyak, squared_error_gradient, total_squared_error_gradient, Mlp, MlpTape};
use super::penalty_binding::{penalty_binding, PenaltyBinding};
use super::standard_normal;
use super::tanh_gaussian::{clamp_log_std, gaussian_kl, log_prob_of, sample};
pub use super::transitions::Transitions;
use crate::rl::adam::Adam;
use crate::rl::fold_map::{FoldMap, Sequential};

/// When and how the hypergradient is taken (the authors' defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct HypergradientConfig {
    /// `H_f`: actor-critic steps between two hypergradient steps.
    pub interval: u64,
    /// Steps before the first hypergradient step.
    pub warmup: u64,
    /// Policy actions per state for the covariances.
    pub actions: usize,
    /// Validation trajectories per hypergradient step (drawn without replacement); `None`
    /// takes all of them.
    pub trajectories: Option<usize>,
    /// States per trajectory at which `chi` is estimated (drawn without replacement, each
    /// weighted by `len / m`, so the sum over the trajectory stays unbiased); `None` takes
    /// every state, the authors' estimator. The importance weights always use every step.
    pub states: Option<usize>,
    pub learning_rate: f64,
    /// `c` of the clip `[-c, c]` on the log importance weights.
    pub log_clip: f64,
    /// Where the discount enters those weights (the authors' code: inside the clip).
    pub weights: ImportanceWeights,
    /// The factor on the reference profile's per-feature gradient fed to Adam (the authors'
    /// [`super::alpha::REFERENCE_DEP_GRADIENT_SCALE`]).
    pub dep_gradient_scale: f64,
}

impl HypergradientConfig {
    /// Hypergradient steps in the first `steps` steps of a run that learns alpha: at the end of
    /// the warm-up and every `interval` steps after it (steps are counted from 1).
    pub fn due_by(&self, steps: u64) -> u64 {
        let interval = self.interval.max(1);
        let first = if self.warmup >= 1 { self.warmup } else { interval };
        if steps < first {
            0
        } else {
            (steps - first) / interval + 1
        }
    }
}

impl Default for HypergradientConfig {
    fn default() -> Self {
        HypergradientConfig {
            interval: 500,
            warmup: 100_000,
            actions: 20,
            trajectories: None,
            states: None,
            learning_rate: 1e-2,
            log_clip: 7.0,
            weights: ImportanceWeights::DiscountInsideClip,
            dep_gradient_scale: super::alpha::REFERENCE_DEP_GRADIENT_SCALE,
        }
    }
}

/// Hyperparameters of the inner actor-critic (the authors' defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct AcBopahConfig {
    pub hidden: usize,
    /// Hidden width of the KL critic; `None`: `int(hidden sqrt |xi|)` (458 for 21 features).
    pub kl_hidden: Option<usize>,
    pub gamma: f32,
    pub tau: f32,
    pub learning_rate: f32,
    pub batch: usize,
    pub heads: usize,
    pub lcb_kappa: f32,
    pub penalty_coefficient: f32,
    /// `L` of the penalty threshold `L sqrt(input dim)`.
    pub lipschitz: f32,
    /// The authors' `total_loss` for the vector KL critic (more than one output): its Q heads'
    /// and V net's squared errors also take the error of the outputs' sum.
    pub kl_total_loss: bool,
    /// `beta` of a conservative valid critic (0: none, the paper's): its Q heads' loss gains
    /// `beta (Q_valid(s, a_pi) - Q_valid(s, a))` on each validation batch
    /// ([`super::ensemble::Ensemble::conservative_step_with`]), so that it rates the policy's
    /// actions away from the validation data below the logged ones. Not in the paper: the
    /// continuous Figure 1 found the valid critic as optimistic there as the reward critic,
    /// which turns the hypergradient (eq. 17's covariance) towards ever smaller alpha.
    pub valid_conservatism: f32,
    pub hypergradient: HypergradientConfig,
}

impl Default for AcBopahConfig {
    fn default() -> Self {
        AcBopahConfig {
            hidden: 100,
            kl_hidden: None,
            gamma: 0.99,
            tau: 0.005,
            learning_rate: 3e-4,
            batch: 64,
            heads: 5,
            lcb_kappa: 1.0,
            penalty_coefficient: 0.02,
            lipschitz: 30.0,
            kl_total_loss: true,
            valid_conservatism: 0.0,
            hypergradient: HypergradientConfig::default(),
        }
    }
}

/// The state features `phi(s)` of eq. 13.
#[derive(Debug, Clone, PartialEq)]
pub enum AlphaFeatures {
    /// `phi(s) = [1]`: one global alpha (KLAC, AC-BOPAH single alpha).
    Constant,
    /// Normalised RBFs with the remainder feature.
    Rbf(RbfFeatures),
}

impl AlphaFeatures {
    pub fn len(&self) -> usize {
        match self {
            AlphaFeatures::Constant => 1,
            AlphaFeatures::Rbf(f) => f.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        false
    }

    pub fn features(&self, obs: &[f32]) -> Vec<f64> {
        match self {
            AlphaFeatures::Constant => vec![1.0],
            AlphaFeatures::Rbf(f) => f.features(&obs.iter().map(|&x| f64::from(x)).collect::<Vec<_>>()),
        }
    }
}

/// One logged validation trajectory (observations standardised like the training data).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ValidationTrajectory {
    pub observations: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
}

/// Losses of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepLosses {
    pub behaviour_nll: f32,
    pub reward_q: f32,
    pub kl_q: f32,
    pub valid_q: f32,
    pub reward_v: f32,
    pub kl_v: f32,
    pub valid_v: f32,
    pub actor: f32,
}

/// Validation trajectories in one piece of a hypergradient: between two pieces the caller of
/// [`AcBopah::hypergradient_interruptible`] may report progress or stop (a piece is a few
/// seconds on one core at the authors' sizes, the whole hypergradient about a minute).
pub const HYPERGRADIENT_CHUNK: usize = 16;

/// The `between` of a caller that never stops.
fn go_on(_: HypergradientProgress) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

/// The result of an interruptible computation run with [`go_on`].
fn went_on<T>(flow: ControlFlow<(), T>) -> T {
    match flow {
        ControlFlow::Continue(value) => value,
        ControlFlow::Break(()) => unreachable!("asked to go on every time"),
    }
}

/// How far a hypergradient has got: `done` of its `total` validation trajectories.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HypergradientProgress {
    pub done: usize,
    pub total: usize,
}

/// What one hypergradient step saw and did.
#[derive(Debug, Clone, PartialEq)]
pub struct HypergradientStep {
    pub step: u64,
    /// `d rho_valid / d xi` (eq. 18).
    pub gradient: Vec<f64>,
    /// `xi` after the ascent step.
    pub xi: Vec<f64>,
}

/// A V net with its target and optimiser.
#[derive(Debug, Clone)]
pub(crate) struct ValueNet {
    pub(crate) net: Mlp,
    pub(crate) target: Mlp,
    pub(crate) opt: Adam<f32>,
    /// Regress with [`total_squared_error_gradient`] (the KL critic's vector V net).
    total_loss: bool,
    /// The step's tape, output gradient, loss gradient and penalty gradient, kept between
    /// steps (each pass overwrites what it reads), so a step allocates and zeroes nothing.
    scratch: ValueScratch,
}

#[derive(Debug, Clone, Default)]
struct ValueScratch {
    tape: MlpTape,
    d_output: Vec<f32>,
    grad: Vec<f32>,
    penalty_grad: Vec<f32>,
}

impl ValueNet {
    fn new(sizes: &[usize], lr: f32, rng: &mut impl Rng) -> ValueNet {
        let net = Mlp::new(sizes, rng);
        let opt = Adam::new(net.params.len(), lr);
        ValueNet {
            target: net.clone(),
            net,
            opt,
            total_loss: false,
            scratch: ValueScratch::default(),
        }
    }

    /// Regression to `y` (`batch x outputs`) plus the gradient penalty; returns the squared error.
    fn step(&mut self, x: &[f32], y: &[f32], coefficient: f32, threshold: f32) -> f32 {
        let b = x.len() / self.net.sizes[0];
        let ValueScratch {
            tape,
            d_output,
            grad,
            penalty_grad,
        } = &mut self.scratch;
        grad.resize(self.net.params.len(), 0.0);
        penalty_grad.resize(self.net.params.len(), 0.0);
        let regression = if self.total_loss {
            total_squared_error_gradient
        } else {
            squared_error_gradient
        };
        let loss = regression(&self.net, x, y, b, tape, d_output, grad);
        // The loss's forward pass on `x` is still on the tape.
        if self
            .net
            .gradient_penalty_after_forward(coefficient, threshold, tape, penalty_grad)
            .is_some()
        {
            for (a, p) in grad.iter_mut().zip(penalty_grad.iter()) {
                *a += p;
            }
        }
        self.opt.descend(&mut self.net.params, grad);
        loss
    }

    fn polyak(&mut self, tau: f32) {
        polyak(&mut self.target, &self.net, tau);
    }

    fn target_values(&self, x: &[f32], b: usize) -> Vec<f32> {
        self.target.predict(x, b)
    }
}

/// A critic: Q ensemble plus V net (eq. 14-16's pairs `theta`, `psi`).
#[derive(Debug, Clone)]
pub struct Critic {
    pub q: Ensemble,
    pub(crate) v: ValueNet,
}

impl Critic {
    #[allow(clippy::too_many_arguments)]
    fn new(od: usize, ad: usize, hidden: usize, outputs: usize, config: &AcBopahConfig, rng: &mut impl Rng) -> Critic {
        let mut q = Ensemble::new(
            config.heads,
            &[od + ad, hidden, hidden, outputs],
            config.learning_rate,
            rng,
        );
        q.gradient_penalty = Some((config.penalty_coefficient, config.lipschitz * ((od + ad) as f32).sqrt()));
        let mut v = ValueNet::new(&[od, hidden, hidden, outputs], config.learning_rate, rng);
        // Only the vector KL critic has more than one output.
        q.total_loss = config.kl_total_loss && outputs > 1;
        v.total_loss = q.total_loss;
        Critic { q, v }
    }

    /// The V net's value at observations (`batch x outputs`).
    pub fn value(&self, obs: &[f32], batch: usize) -> Vec<f32> {
        self.v.net.predict(obs, batch)
    }

    /// The LCB over heads at `[s, a]` rows (`batch x outputs`).
    pub fn lcb(&self, sa: &[f32], batch: usize, kappa: f32) -> Vec<f32> {
        self.lcb_with(&Sequential, sa, batch, kappa)
    }

    /// [`Critic::lcb`] with the heads run by `map`.
    pub fn lcb_with(&self, map: &impl FoldMap, sa: &[f32], batch: usize, kappa: f32) -> Vec<f32> {
        self.lcb_of(&self.q.predict_with(map, sa, batch), kappa)
    }

    /// The LCB over heads of this critic's predictions `heads` (from `q.predict`).
    pub fn lcb_of(&self, heads: &[f32], kappa: f32) -> Vec<f32> {
        vector_lower_confidence_bound(heads, self.q.len(), self.q.outputs, kappa)
    }
}

/// How hard the gradient penalty binds on each critic's Q heads ([`AcBopah::penalty_binding`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct CriticPenaltyBinding {
    pub reward: Option<PenaltyBinding>,
    pub kl: Option<PenaltyBinding>,
    /// None where alpha is fixed (KLAC has no valid critic).
    pub valid: Option<PenaltyBinding>,
}

/// The critics at policy actions drawn at some states of a validation trajectory
/// ([`AcBopah::critic_draws`]): `actions` rows per state.
#[derive(Debug, Clone)]
pub struct CriticDraws {
    pub actions: usize,
    /// LCB of the reward critic (`rows`).
    pub reward: Vec<f32>,
    /// LCB of the KL critic (`rows x |xi|`).
    pub kl: Vec<f32>,
    /// The valid critic's heads (as `Ensemble::predict` lays them out), reduced by the caller.
    pub valid_heads: Vec<f32>,
}

/// The agent.
#[derive(Debug, Clone)]
pub struct AcBopah {
    pub config: AcBopahConfig,
    pub observation_dim: usize,
    pub action_dim: usize,
    pub features: AlphaFeatures,
    pub alpha: AlphaParameters,
    pub ascent: AlphaAscent,
    pub actor: Mlp,
    pub(crate) actor_opt: Adam<f32>,
    pub behaviour: BehaviourModel,
    pub reward: Critic,
    pub kl: Critic,
    pub valid: Critic,
    /// Actor-critic steps taken.
    pub steps: u64,
}

pub(crate) fn rows_with(obs: &[f32], od: usize, act: &[f32], ad: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(obs.len() + act.len());
    for (o, a) in obs.chunks(od).zip(act.chunks(ad)) {
        out.extend_from_slice(o);
        out.extend_from_slice(a);
    }
    out
}

impl AcBopah {
    pub fn new(
        observation_dim: usize,
        action_dim: usize,
        features: AlphaFeatures,
        alpha: AlphaParameters,
        config: AcBopahConfig,
        rng: &mut impl Rng,
    ) -> AcBopah {
        assert_eq!(features.len(), alpha.len(), "one xi per feature");
        let (od, ad, h, lr) = (observation_dim, action_dim, config.hidden, config.learning_rate);
        let d = features.len();
        let kl_hidden = config
            .kl_hidden
            .unwrap_or_else(|| (h as f64 * (d as f64).sqrt()) as usize);
        let actor = Mlp::new(&[od, h, h, 2 * ad], rng);
        let actor_opt = Adam::new(actor.params.len(), lr);
        AcBopah {
            behaviour: BehaviourModel::new(od, ad, h, lr, rng),
            reward: Critic::new(od, ad, h, 1, &config, rng),
            kl: Critic::new(od, ad, kl_hidden, d, &config, rng),
            valid: Critic::new(od, ad, h, 1, &config, rng),
            actor,
            actor_opt,
            ascent: AlphaAscent::new(alpha.log_parameters().len(), config.hypergradient.learning_rate),
            observation_dim,
            action_dim,
            features,
            alpha,
            config,
            steps: 0,
        }
    }

    /// KLAC: one KL output, `xi = [alpha]` held fixed.
    pub fn klac(
        observation_dim: usize,
        action_dim: usize,
        alpha: f64,
        config: AcBopahConfig,
        rng: &mut impl Rng,
    ) -> AcBopah {
        AcBopah::new(
            observation_dim,
            action_dim,
            AlphaFeatures::Constant,
            AlphaParameters::Fixed { xi: vec![alpha] },
            config,
            rng,
        )
    }

    /// `alpha(s)` at one observation.
    pub fn alpha_at(&self, obs: &[f32]) -> f64 {
        alpha_at(&self.alpha.xi(), &self.features.features(obs))
    }

    /// The policy's pre-tanh Gaussian at one observation: (means, log stds).
    pub fn policy_gaussian(&self, obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let ad = self.action_dim;
        let out = self.actor.predict(obs, 1);
        (
            out[..ad].to_vec(),
            out[ad..].iter().map(|&r| clamp_log_std(r).0).collect(),
        )
    }

    /// The policy's mean action in (-1, 1).
    pub fn mean_action(&self, obs: &[f32]) -> Vec<f32> {
        self.policy_gaussian(obs).0.iter().map(|m| m.tanh()).collect()
    }

    /// Reparameterised policy actions at `obs` (`batch x O`) for noise `eps`, and each state's
    /// `KL(pi || mu_hat)`.
    fn policy_actions(&self, obs: &[f32], eps: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (od, ad) = (self.observation_dim, self.action_dim);
        let b = obs.len() / od;
        let out = self.actor.predict(obs, b);
        let mu = self.behaviour.net.predict(obs, b);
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
        (a_pi, kl)
    }

    /// Update one reward-type critic (reward or valid) on a batch; returns (Q loss, V loss).
    fn reward_critic_step(
        &mut self,
        map: &impl FoldMap,
        valid: bool,
        batch: &Transitions,
        a_pi: &[f32],
        rng: &mut impl Rng,
    ) -> (f32, f32) {
        let (od, ad, b) = (self.observation_dim, self.action_dim, batch.len());
        let c = self.config.clone();
        let critic = if valid { &mut self.valid } else { &mut self.reward };
        let v_next = critic.v.target_values(&batch.next_observations, b);
        let y: Vec<f32> = (0..b)
            .map(|i| batch.rewards[i] + c.gamma * (1.0 - batch.terminals[i]) * v_next[i])
            .collect();
        let w = batch.bootstrap_weights(c.heads, rng);
        let sa = rows_with(&batch.observations, od, &batch.actions, ad);
        let q_loss = if valid && c.valid_conservatism > 0.0 {
            let sa_pi = rows_with(&batch.observations, od, a_pi, ad);
            critic
                .q
                .conservative_step_with(map, &sa, &y, &w, &sa_pi, c.valid_conservatism)
        } else {
            critic.q.regression_step_with(map, &sa, &y, &w)
        };
        let lcb = critic.lcb_with(map, &rows_with(&batch.observations, od, a_pi, ad), b, c.lcb_kappa);
        let threshold = c.lipschitz * (od as f32).sqrt();
        let v_loss = critic
            .v
            .step(&batch.observations, &lcb, c.penalty_coefficient, threshold);
        (q_loss, v_loss)
    }

    /// One actor-critic step on uniformly drawn batches of `train` (and of `valid`, for the
    /// valid critic when `xi` is learned), then a hypergradient step if one is due.
    pub fn step(
        &mut self,
        train: &Transitions,
        valid: &Transitions,
        trajectories: &[ValidationTrajectory],
        rng: &mut impl Rng,
    ) -> (StepLosses, Option<HypergradientStep>) {
        self.step_with(&Sequential, train, valid, trajectories, rng)
    }

    /// [`AcBopah::step`] with the critics' heads (and the hypergradient's trajectories) run by
    /// `map`; the numbers are the same for every map.
    pub fn step_with(
        &mut self,
        map: &impl FoldMap,
        train: &Transitions,
        valid: &Transitions,
        trajectories: &[ValidationTrajectory],
        rng: &mut impl Rng,
    ) -> (StepLosses, Option<HypergradientStep>) {
        went_on(self.step_interruptible(map, train, valid, trajectories, rng, &mut go_on))
    }

    /// [`AcBopah::step_with`], asking `between` whether to go on between two pieces of a
    /// hypergradient (every [`HYPERGRADIENT_CHUNK`] validation trajectories), so that a caller
    /// can report on and stop a step that takes tens of seconds. `Break` leaves the agent half
    /// stepped (its critics and actor moved, alpha not): a caller that stops drops it, or goes
    /// back to a checkpoint. The numbers of a step that goes on are those of [`AcBopah::step_with`].
    pub fn step_interruptible(
        &mut self,
        map: &impl FoldMap,
        train: &Transitions,
        valid: &Transitions,
        trajectories: &[ValidationTrajectory],
        rng: &mut impl Rng,
        between: &mut dyn FnMut(HypergradientProgress) -> ControlFlow<()>,
    ) -> ControlFlow<(), (StepLosses, Option<HypergradientStep>)> {
        let (od, ad, b) = (self.observation_dim, self.action_dim, self.config.batch);
        let c = self.config.clone();
        let d = self.features.len();
        let mut batch = Transitions::default();
        train.sample_into(b, rng, &mut batch);
        let mut grad = Vec::new();
        let mut losses = StepLosses {
            behaviour_nll: self
                .behaviour
                .train_step(&batch.observations, &batch.actions, &mut grad),
            ..StepLosses::default()
        };

        let eps: Vec<f32> = (0..b * ad).map(|_| standard_normal(rng)).collect();
        let (a_pi, kl) = self.policy_actions(&batch.observations, &eps);
        (losses.reward_q, losses.reward_v) = self.reward_critic_step(map, false, &batch, &a_pi, rng);

        // The vector KL critic.
        let vkl_next = self.kl.v.target_values(&batch.next_observations, b);
        let y_kl: Vec<f32> = (0..b * d)
            .map(|i| c.gamma * (1.0 - batch.terminals[i / d]) * vkl_next[i])
            .collect();
        let w_kl = batch.bootstrap_weights(c.heads, rng);
        let sa = rows_with(&batch.observations, od, &batch.actions, ad);
        losses.kl_q = self.kl.q.regression_step_with(map, &sa, &y_kl, &w_kl);
        let phi: Vec<Vec<f64>> = batch
            .observations
            .chunks(od)
            .map(|s| self.features.features(s))
            .collect();
        let lcb_kl = self
            .kl
            .lcb_with(map, &rows_with(&batch.observations, od, &a_pi, ad), b, c.lcb_kappa);
        let y_vkl: Vec<f32> = (0..b * d)
            .map(|i| lcb_kl[i] - (phi[i / d][i % d] as f32) * kl[i / d])
            .collect();
        let threshold = c.lipschitz * (od as f32).sqrt();
        losses.kl_v = self
            .kl
            .v
            .step(&batch.observations, &y_vkl, c.penalty_coefficient, threshold);

        if self.alpha.is_learned() && !valid.is_empty() {
            let mut vbatch = Transitions::default();
            valid.sample_into(b, rng, &mut vbatch);
            let eps: Vec<f32> = (0..b * ad).map(|_| standard_normal(rng)).collect();
            let (va_pi, _) = self.policy_actions(&vbatch.observations, &eps);
            (losses.valid_q, losses.valid_v) = self.reward_critic_step(map, true, &vbatch, &va_pi, rng);
        }

        // Actor with alpha(s) = xi . phi(s).
        let xi = self.alpha.xi();
        let xi32: Vec<f32> = xi.iter().map(|&x| x as f32).collect();
        let alphas: Vec<f32> = phi.iter().map(|p| alpha_at(&xi, p) as f32).collect();
        let eps: Vec<f32> = (0..b * ad).map(|_| standard_normal(rng)).collect();
        losses.actor = kl_regularised_actor_loss_gradient_with(
            map,
            &self.actor,
            &self.behaviour,
            &self.reward.q,
            &self.kl.q,
            &xi32,
            &alphas,
            &batch.observations,
            &eps,
            &mut grad,
        );
        self.actor_opt.descend(&mut self.actor.params, &grad);
        for critic in [&mut self.reward, &mut self.kl, &mut self.valid] {
            critic.v.polyak(c.tau);
        }
        self.steps += 1;

        let h = &c.hypergradient;
        let due = self.alpha.is_learned()
            && !trajectories.is_empty()
            && self.steps >= h.warmup
            && (self.steps - h.warmup).is_multiple_of(h.interval.max(1));
        let hyper = if due {
            let gradient = self.hypergradient_interruptible(map, trajectories, rng, between)?;
            self.ascent.ascend(&mut self.alpha, &gradient, h.dep_gradient_scale);
            Some(HypergradientStep {
                step: self.steps,
                gradient,
                xi: self.alpha.xi(),
            })
        } else {
            None
        };
        ControlFlow::Continue((losses, hyper))
    }

    /// `log pi(a_t|s_t) - log mu_hat(a_t|s_t)` along a trajectory.
    pub fn log_ratios(&self, t: &ValidationTrajectory) -> Vec<f64> {
        let ad = self.action_dim;
        let n = t.rewards.len();
        let pi = self.actor.predict(&t.observations, n);
        let mu = self.behaviour.net.predict(&t.observations, n);
        (0..n)
            .map(|i| {
                (0..ad)
                    .map(|j| {
                        let a = t.actions[i * ad + j];
                        let lp = log_prob_of(pi[i * 2 * ad + j], clamp_log_std(pi[i * 2 * ad + ad + j]).0, a);
                        let lm = log_prob_of(mu[i * 2 * ad + j], clamp_log_std(mu[i * 2 * ad + ad + j]).0, a);
                        f64::from(lp - lm)
                    })
                    .sum()
            })
            .collect()
    }

    /// The validation trajectories one hypergradient step uses: all, or a draw of them.
    fn picked_trajectories(&self, count: usize, rng: &mut impl Rng) -> Vec<usize> {
        match self.config.hypergradient.trajectories {
            Some(m) if m < count => sample_indices(rng, count, m).into_vec(),
            _ => (0..count).collect(),
        }
    }

    /// Eq. 17's `chi(s_t)` at the given states of one trajectory, from the LCB of each critic
    /// at `hypergradient.actions` policy actions per state.
    fn chi_at(&self, t: &ValidationTrajectory, states: &[usize], rng: &mut impl Rng) -> Vec<Vec<f64>> {
        self.chi_with_noise(t, states, &self.policy_noise(states.len(), rng))
    }

    /// [`AcBopah::chi_at`] with the policy's noise drawn beforehand ([`AcBopah::policy_noise`]).
    fn chi_with_noise(&self, t: &ValidationTrajectory, states: &[usize], eps: &[f32]) -> Vec<Vec<f64>> {
        let draws = self.critic_draws_with_noise(t, states, eps);
        self.chi_from(
            t,
            states,
            &draws,
            &self.valid.lcb_of(&draws.valid_heads, self.config.lcb_kappa),
        )
    }

    /// The critics at `hypergradient.actions` policy actions per state (rows state-major): the
    /// reward and KL critics' LCBs, and the valid critic's heads unreduced.
    pub(super) fn critic_draws(&self, t: &ValidationTrajectory, states: &[usize], rng: &mut impl Rng) -> CriticDraws {
        self.critic_draws_with_noise(t, states, &self.policy_noise(states.len(), rng))
    }

    /// The standard normal noise of `hypergradient.actions` policy actions at each of `states`
    /// states, as [`AcBopah::critic_draws`] draws it.
    fn policy_noise(&self, states: usize, rng: &mut impl Rng) -> Vec<f32> {
        let n_a = self.config.hypergradient.actions.max(2);
        (0..states * n_a * self.action_dim)
            .map(|_| standard_normal(rng))
            .collect()
    }

    /// [`AcBopah::critic_draws`] for the noise `eps` of [`AcBopah::policy_noise`].
    fn critic_draws_with_noise(&self, t: &ValidationTrajectory, states: &[usize], eps: &[f32]) -> CriticDraws {
        let (od, ad) = (self.observation_dim, self.action_dim);
        let (n_a, kappa) = (self.config.hypergradient.actions.max(2), self.config.lcb_kappa);
        // n_a policy actions per state, as rows [s_t, a].
        let obs: Vec<f32> = states
            .iter()
            .flat_map(|&s| {
                std::iter::repeat_n(&t.observations[s * od..(s + 1) * od], n_a)
                    .flatten()
                    .copied()
            })
            .collect();
        let (a_pi, _) = self.policy_actions(&obs, eps);
        let sa = rows_with(&obs, od, &a_pi, ad);
        let rows = states.len() * n_a;
        CriticDraws {
            actions: n_a,
            reward: self.reward.lcb(&sa, rows, kappa),
            kl: self.kl.lcb(&sa, rows, kappa),
            valid_heads: self.valid.q.predict(&sa, rows),
        }
    }

    /// Eq. 17's `chi(s_t)` at `states` from `draws`, with `q_valid` the valid critic's reduced
    /// values at the same rows.
    pub(super) fn chi_from(
        &self,
        t: &ValidationTrajectory,
        states: &[usize],
        draws: &CriticDraws,
        q_valid: &[f32],
    ) -> Vec<Vec<f64>> {
        let od = self.observation_dim;
        let (n_a, d, xi) = (draws.actions, self.features.len(), self.alpha.xi());
        states
            .iter()
            .enumerate()
            .map(|(k, &s)| {
                let phi = self.features.features(&t.observations[s * od..(s + 1) * od]);
                state_hypergradient(
                    &phi,
                    &xi,
                    &draws.reward[k * n_a..(k + 1) * n_a],
                    &draws.kl[k * n_a * d..(k + 1) * n_a * d],
                    &q_valid[k * n_a..(k + 1) * n_a],
                )
            })
            .collect()
    }

    /// Eq. 18's parts over (a draw of) the validation trajectories: `chi` at every state and the
    /// log ratios, for [`super::hypergradient::trajectory_hypergradient`] (a test oracle; it
    /// draws what [`AcBopah::hypergradient`] draws when that takes every state).
    pub fn hypergradient_parts(
        &self,
        trajectories: &[ValidationTrajectory],
        rng: &mut impl Rng,
    ) -> (Vec<Vec<Vec<f64>>>, Vec<Vec<f64>>) {
        self.picked_trajectories(trajectories.len(), rng)
            .into_iter()
            .map(|i| {
                let t = &trajectories[i];
                let all: Vec<usize> = (0..t.rewards.len()).collect();
                (self.chi_at(t, &all, rng), self.log_ratios(t))
            })
            .unzip()
    }

    /// The floating-point operations of one hypergradient over `trajectories` (its matrix
    /// products, as [`super::matmul::flops`] counts them): exact when it takes every trajectory,
    /// the expectation over the draw when it takes `hypergradient.trajectories` of them. Per
    /// trajectory: the actor and behaviour model at its states (the log ratios), and at
    /// `hypergradient.actions` rows per state drawn for chi, the actor and behaviour model (the
    /// policy's actions) and every head of the reward, KL and valid critics.
    pub fn hypergradient_flops(&self, trajectories: &[ValidationTrajectory]) -> u64 {
        let h = &self.config.hypergradient;
        let n_a = h.actions.max(2);
        let per_trajectory = |len: usize| {
            let rows = h.states.map_or(len, |m| m.min(len)) * n_a;
            let critics: u64 = [&self.reward, &self.kl, &self.valid]
                .iter()
                .flat_map(|c| &c.q.heads)
                .map(|head| head.forward_flops(rows))
                .sum();
            let policies = self.actor.forward_flops(len + rows) + self.behaviour.net.forward_flops(len + rows);
            (critics + policies) as f64
        };
        let all: f64 = trajectories.iter().map(|t| per_trajectory(t.rewards.len())).sum();
        let count = trajectories.len();
        let picked = h.trajectories.map_or(count, |m| m.min(count));
        (all * picked as f64 / count.max(1) as f64).round() as u64
    }

    /// Eq. 18's `d rho_valid / d xi` over (a draw of) the validation trajectories, with `chi`
    /// at every state or at a uniform draw of `hypergradient.states` states per trajectory.
    pub fn hypergradient(&self, trajectories: &[ValidationTrajectory], rng: &mut impl Rng) -> Vec<f64> {
        self.hypergradient_with(&Sequential, trajectories, rng)
    }

    /// [`AcBopah::hypergradient`] with the trajectories run by `map`. Every random draw is made
    /// first, in the order one pass over the trajectories makes it, and the per-state terms are
    /// summed in that order, so the result is the same for every map.
    pub fn hypergradient_with(
        &self,
        map: &impl FoldMap,
        trajectories: &[ValidationTrajectory],
        rng: &mut impl Rng,
    ) -> Vec<f64> {
        went_on(self.hypergradient_interruptible(map, trajectories, rng, &mut go_on))
    }

    /// [`AcBopah::hypergradient_with`], run [`HYPERGRADIENT_CHUNK`] trajectories at a time with
    /// `between` asked after each piece but the last whether to go on. The pieces' terms are
    /// summed in the same order, so a hypergradient that goes on is the same to the last bit.
    pub fn hypergradient_interruptible(
        &self,
        map: &impl FoldMap,
        trajectories: &[ValidationTrajectory],
        rng: &mut impl Rng,
        between: &mut dyn FnMut(HypergradientProgress) -> ControlFlow<()>,
    ) -> ControlFlow<(), Vec<f64>> {
        let h = &self.config.hypergradient;
        let gamma = f64::from(self.config.gamma);
        // Per picked trajectory: the states chi is estimated at, the weight that keeps the sum
        // unbiased, and the policy's noise at those states.
        let mut draws: Vec<(usize, Vec<usize>, f64, Vec<f32>)> = self
            .picked_trajectories(trajectories.len(), rng)
            .into_iter()
            .map(|i| {
                let len = trajectories[i].rewards.len();
                let (states, scale) = match h.states {
                    Some(m) if m < len => {
                        let mut s = sample_indices(rng, len, m).into_vec();
                        s.sort_unstable();
                        (s, len as f64 / m as f64)
                    }
                    _ => ((0..len).collect(), 1.0),
                };
                let eps = self.policy_noise(states.len(), rng);
                (i, states, scale, eps)
            })
            .collect();
        let picked = draws.len();
        let term = |(i, states, scale, eps): &mut (usize, Vec<usize>, f64, Vec<f32>)| {
            let t = &trajectories[*i];
            let weights = clipped_state_weights(&self.log_ratios(t), gamma, h.log_clip, h.weights);
            let chi = self.chi_with_noise(t, states, eps);
            states
                .iter()
                .zip(chi)
                .map(|(&s, c)| (*scale * weights[s], c))
                .collect::<Vec<_>>()
        };
        let mut terms = Vec::with_capacity(picked);
        for chunk in draws.chunks_mut(HYPERGRADIENT_CHUNK) {
            if !terms.is_empty() {
                between(HypergradientProgress {
                    done: terms.len(),
                    total: picked,
                })?;
            }
            terms.extend(map.map(chunk, &term));
        }
        let mut total = vec![0.0f64; self.features.len()];
        for (weight, chi) in terms.iter().flatten() {
            for (acc, c) in total.iter_mut().zip(chi) {
                *acc += weight * c;
            }
        }
        let n = picked.max(1) as f64;
        ControlFlow::Continue(total.into_iter().map(|t| t / n).collect())
    }

    /// How hard the gradient penalty binds on the Q heads ([`super::penalty_binding`]) at the
    /// first `rows` samples of `train` (reward and KL critics) and of `valid` (the valid critic,
    /// where alpha is learned), with their logged actions. Reads the networks only.
    pub fn penalty_binding(&self, train: &Transitions, valid: &Transitions, rows: usize) -> CriticPenaltyBinding {
        let at = |critic: &Critic, t: &Transitions| {
            let (_, threshold) = critic.q.gradient_penalty?;
            let (n, od, ad) = (rows.min(t.rewards.len()), t.observation_dim, t.action_dim);
            let x = rows_with(&t.observations[..n * od], od, &t.actions[..n * ad], ad);
            penalty_binding(&critic.q.heads, &x, n, threshold)
        };
        CriticPenaltyBinding {
            reward: at(&self.reward, train),
            kl: at(&self.kl, train),
            valid: if self.alpha.is_learned() {
                at(&self.valid, valid)
            } else {
                None
            },
        }
    }

    /// The two validation-return estimates: the valid critic's mean `V_valid(s_0)` over the
    /// trajectories' first states, and the clipped per-decision IS estimate.
    pub fn validation_returns(&self, trajectories: &[ValidationTrajectory]) -> (f64, f64) {
        let od = self.observation_dim;
        let starts: Vec<f32> = trajectories
            .iter()
            .flat_map(|t| t.observations[..od].iter().copied())
            .collect();
        let n = trajectories.len();
        let critic = if n == 0 {
            0.0
        } else {
            self.valid.value(&starts, n).iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64
        };
        let rewards: Vec<Vec<f64>> = trajectories
            .iter()
            .map(|t| t.rewards.iter().map(|&r| f64::from(r)).collect())
            .collect();
        let ratios: Vec<Vec<f64>> = trajectories.iter().map(|t| self.log_ratios(t)).collect();
        let is = clipped_is_return(
            &rewards,
            &ratios,
            f64::from(self.config.gamma),
            self.config.hypergradient.log_clip,
            self.config.hypergradient.weights,
        );
        (critic, is)
    }
}
