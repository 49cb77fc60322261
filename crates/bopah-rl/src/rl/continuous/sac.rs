//! Soft actor-critic (Haarnoja et al. 2018), the online learner that produces the behaviour
//! policy of the paper's continuous experiments (the authors' code: hidden 100, gamma 0.99,
//! tau 0.005, Adam 3e-4, batch 64, automatic entropy coefficient with target `-dim(A)`),
//! built on the fused [`Mlp`]: twin critics with Polyak targets, a tanh-Gaussian actor trained
//! through the reparameterisation, and `log alpha` tuned towards the target entropy.
//! Actions are in (-1, 1); callers scale them to the environment's range.

use rand::Rng;

use super::mlp::{polyak, Mlp, MlpTape};
use super::tanh_gaussian::{clamp_log_std, sample};
use super::transitions::Transitions;
use super::{concat_rows, standard_normal};
use crate::rl::adam::Adam;
use crate::rl::envs::environment::Environment;
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion};

/// SAC's hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SacConfig {
    pub hidden: usize,
    pub gamma: f32,
    pub tau: f32,
    pub learning_rate: f32,
    pub batch: usize,
    /// Uniformly random actions for this many environment steps before the policy acts.
    pub random_steps: usize,
    /// Updates start once the buffer holds this many transitions.
    pub learning_starts: usize,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig {
            hidden: 100,
            gamma: 0.99,
            tau: 0.005,
            learning_rate: 3e-4,
            batch: 64,
            random_steps: 1000,
            learning_starts: 1000,
        }
    }
}

/// SAC's replay buffer: every transition seen so far.
pub type ReplayBuffer = Transitions;

/// Losses of one update, for monitoring.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SacLosses {
    pub critic: f32,
    pub actor: f32,
    pub alpha: f32,
    pub entropy_coefficient: f32,
}

/// The agent.
#[derive(Debug, Clone)]
pub struct Sac {
    pub config: SacConfig,
    pub observation_dim: usize,
    pub action_dim: usize,
    /// Outputs `[means (A), raw log stds (A)]`.
    pub actor: Mlp,
    pub critics: [Mlp; 2],
    pub targets: [Mlp; 2],
    pub log_alpha: f32,
    pub target_entropy: f32,
    actor_opt: Adam<f32>,
    critic_opts: [Adam<f32>; 2],
    alpha_opt: Adam<f32>,
    scratch: Scratch,
}

#[derive(Debug, Clone, Default)]
struct Scratch {
    actor_tape: MlpTape,
    critic_tape: MlpTape,
    batch: Transitions,
    sa: Vec<f32>,
    y: Vec<f32>,
    d_out: Vec<f32>,
    grad: Vec<f32>,
    eps: Vec<f32>,
}

impl Sac {
    pub fn new(observation_dim: usize, action_dim: usize, config: SacConfig, rng: &mut impl Rng) -> Sac {
        let h = config.hidden;
        let actor = Mlp::new(&[observation_dim, h, h, 2 * action_dim], rng);
        let sizes = [observation_dim + action_dim, h, h, 1];
        let critics = [Mlp::new(&sizes, rng), Mlp::new(&sizes, rng)];
        let lr = config.learning_rate;
        let opt = |n| Adam::new(n, lr);
        Sac {
            actor_opt: opt(actor.params.len()),
            critic_opts: [opt(critics[0].params.len()), opt(critics[1].params.len())],
            alpha_opt: opt(1),
            targets: critics.clone(),
            critics,
            actor,
            log_alpha: 0.0,
            target_entropy: -(action_dim as f32),
            observation_dim,
            action_dim,
            config,
            scratch: Scratch::default(),
        }
    }

    /// An action in (-1, 1): sampled, or the mean's tanh when not `stochastic`.
    pub fn act(&self, obs: &[f32], stochastic: bool, rng: &mut impl Rng) -> Vec<f32> {
        let mut tape = MlpTape::default();
        let out = self.actor.forward(obs, 1, &mut tape);
        let a_n = self.action_dim;
        (0..a_n)
            .map(|j| {
                if stochastic {
                    sample(out[j], clamp_log_std(out[a_n + j]).0, standard_normal(rng)).action
                } else {
                    out[j].tanh()
                }
            })
            .collect()
    }

    /// `(means, clamped log stds)` of the actor at one observation.
    pub fn distribution(&self, obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let mut tape = MlpTape::default();
        let out = self.actor.forward(obs, 1, &mut tape);
        let a_n = self.action_dim;
        (
            out[..a_n].to_vec(),
            out[a_n..].iter().map(|l| clamp_log_std(*l).0).collect(),
        )
    }

    /// The actor's loss `mean_b(alpha log pi(a_b|s_b) - min_k Q_k(s_b, a_b))` with
    /// `a_b = tanh(m + exp(ls) eps_b)` for the given noise, its gradient with respect to the
    /// actor's parameters (into `grad`), and the mean log-probability.
    pub fn actor_loss_gradient(&self, obs: &[f32], eps: &[f32], grad: &mut Vec<f32>) -> (f32, f32) {
        let (od, ad) = (self.observation_dim, self.action_dim);
        let b = obs.len() / od;
        let alpha = self.log_alpha.exp();
        let mut actor_tape = MlpTape::default();
        let out = self.actor.forward(obs, b, &mut actor_tape).to_vec();
        let mut samples = Vec::with_capacity(b * ad);
        let mut logp = vec![0.0f32; b];
        let mut acts = Vec::with_capacity(b * ad);
        for r in 0..b {
            for j in 0..ad {
                let (ls, passes) = clamp_log_std(out[r * 2 * ad + ad + j]);
                let smp = sample(out[r * 2 * ad + j], ls, eps[r * ad + j]);
                acts.push(smp.action);
                logp[r] += smp.log_prob;
                samples.push((smp, passes));
            }
        }
        let mut sa = Vec::with_capacity(b * (od + ad));
        concat_rows(&mut sa, obs, od, &acts, ad);
        let (mut q, mut dq_da) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
        let ones = vec![1.0f32; b];
        let mut tape = MlpTape::default();
        for k in 0..2 {
            q[k] = self.critics[k].forward(&sa, b, &mut tape).to_vec();
            self.critics[k].input_gradient(&mut tape, &ones);
            dq_da[k] = tape.input_grad.clone();
        }
        let mut loss = 0.0;
        let mut d_out = vec![0.0f32; b * 2 * ad];
        for r in 0..b {
            let k = if q[0][r] <= q[1][r] { 0 } else { 1 };
            loss += (alpha * logp[r] - q[k][r]) / b as f32;
            for j in 0..ad {
                let (smp, passes) = samples[r * ad + j];
                let dq = dq_da[k][r * (od + ad) + od + j];
                d_out[r * 2 * ad + j] = (alpha * smp.dlogp_dmean - dq * smp.da_dmean) / b as f32;
                if passes {
                    d_out[r * 2 * ad + ad + j] = (alpha * smp.dlogp_dlogstd - dq * smp.da_dlogstd) / b as f32;
                }
            }
        }
        grad.resize(self.actor.params.len(), 0.0);
        self.actor.backward(&mut actor_tape, &d_out, grad, false);
        (loss, logp.iter().sum::<f32>() / b as f32)
    }

    /// One gradient step of both critics, the actor and the entropy coefficient.
    pub fn update(&mut self, buffer: &ReplayBuffer, rng: &mut impl Rng) -> SacLosses {
        let (od, ad, b) = (self.observation_dim, self.action_dim, self.config.batch);
        let s = &mut self.scratch;
        buffer.sample_into(b, rng, &mut s.batch);
        let alpha = self.log_alpha.exp();

        // Critic targets: y = r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a'|s')).
        s.eps.clear();
        s.eps.extend((0..b * ad).map(|_| standard_normal(rng)));
        let out = self
            .actor
            .forward(&s.batch.next_observations, b, &mut s.actor_tape)
            .to_vec();
        let mut next_act = Vec::with_capacity(b * ad);
        let mut next_logp = vec![0.0f32; b];
        for r in 0..b {
            for j in 0..ad {
                let (ls, _) = clamp_log_std(out[r * 2 * ad + ad + j]);
                let smp = sample(out[r * 2 * ad + j], ls, s.eps[r * ad + j]);
                next_act.push(smp.action);
                next_logp[r] += smp.log_prob;
            }
        }
        concat_rows(&mut s.sa, &s.batch.next_observations, od, &next_act, ad);
        let q0 = self.targets[0].forward(&s.sa, b, &mut s.critic_tape).to_vec();
        let q1 = self.targets[1].forward(&s.sa, b, &mut s.critic_tape);
        s.y.clear();
        for r in 0..b {
            let v = q0[r].min(q1[r]) - alpha * next_logp[r];
            s.y.push(s.batch.rewards[r] + self.config.gamma * (1.0 - s.batch.terminals[r]) * v);
        }

        // Critics: mean (Q(s, a) - y)^2.
        concat_rows(&mut s.sa, &s.batch.observations, od, &s.batch.actions, ad);
        let mut critic_loss = 0.0;
        for k in 0..2 {
            let q = self.critics[k].forward(&s.sa, b, &mut s.critic_tape);
            s.d_out.clear();
            for (qv, y) in q.iter().zip(&s.y) {
                critic_loss += (qv - y) * (qv - y) / b as f32;
                s.d_out.push(2.0 * (qv - y) / b as f32);
            }
            s.grad.resize(self.critics[k].params.len(), 0.0);
            self.critics[k].backward(&mut s.critic_tape, &s.d_out, &mut s.grad, false);
            self.critic_opts[k].descend(&mut self.critics[k].params, &s.grad);
        }

        // Actor: mean(alpha log pi(a|s) - min_k Q_k(s, a)), a reparameterised.
        s.eps.clear();
        s.eps.extend((0..b * ad).map(|_| standard_normal(rng)));
        let (obs, eps) = (std::mem::take(&mut s.batch.observations), std::mem::take(&mut s.eps));
        let mut grad = std::mem::take(&mut s.grad);
        let (actor_loss, mean_logp) = self.actor_loss_gradient(&obs, &eps, &mut grad);
        self.actor_opt.descend(&mut self.actor.params, &grad);
        (self.scratch.batch.observations, self.scratch.eps, self.scratch.grad) = (obs, eps, grad);

        // Entropy coefficient: loss -log_alpha * mean(log pi + target entropy).
        let g = -(mean_logp + self.target_entropy);
        let mut la = [self.log_alpha];
        self.alpha_opt.descend(&mut la, &[g]);
        self.log_alpha = la[0];

        for k in 0..2 {
            polyak(&mut self.targets[k], &self.critics[k], self.config.tau);
        }
        SacLosses {
            critic: critic_loss / 2.0,
            actor: actor_loss,
            alpha: -self.log_alpha * (mean_logp + self.target_entropy),
            entropy_coefficient: alpha,
        }
    }
}

/// Pendulum observation as f32.
pub fn pendulum_observation(env: &Pendulum) -> [f32; 3] {
    let o = env.observation();
    [o[0] as f32, o[1] as f32, o[2] as f32]
}

/// Train SAC online on Pendulum for `steps` environment steps; see [`train_online`].
pub fn train_on_pendulum(
    version: PendulumVersion,
    steps: usize,
    config: SacConfig,
    rng: &mut impl Rng,
    progress: &mut dyn FnMut(usize, f64),
) -> Sac {
    train_online(&mut Pendulum::at(version, 0.0, 0.0), steps, config, rng, progress)
}

/// Train SAC online in `env` for `steps` environment steps (one update per step once the
/// buffer holds `learning_starts` transitions; uniform random actions for the first
/// `random_steps`). Actions in (-1, 1) are scaled by the environment's `max_action`. A terminal
/// step is stored as absorbing, a timeout is not. `progress(step, episode_return)` is called at
/// each episode end.
pub fn train_online<R: Rng>(
    env: &mut dyn Environment,
    steps: usize,
    config: SacConfig,
    rng: &mut R,
    progress: &mut dyn FnMut(usize, f64),
) -> Sac {
    let (od, ad, scale) = (env.observation_dim(), env.action_dim(), env.max_action());
    let mut agent = Sac::new(od, ad, config, rng);
    let mut buffer = ReplayBuffer::new(od, ad);
    let mut obs = as_f32(&env.reset(rng));
    let mut episode_return = 0.0;
    for t in 0..steps {
        let a: Vec<f32> = if t < agent.config.random_steps {
            (0..ad).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
        } else {
            agent.act(&obs, true, rng)
        };
        let action: Vec<f64> = a.iter().map(|&a| f64::from(a) * scale).collect();
        let step = env.step(&action);
        episode_return += step.reward;
        let next = as_f32(&step.observation);
        buffer.push(&obs, &a, step.reward as f32, &next, step.terminal);
        if buffer.len() >= agent.config.learning_starts.max(agent.config.batch) {
            agent.update(&buffer, rng);
        }
        if step.terminal || step.timeout {
            progress(t + 1, episode_return);
            obs = as_f32(&env.reset(rng));
            episode_return = 0.0;
        } else {
            obs = next;
        }
    }
    agent
}

/// An observation as the networks take it.
pub fn as_f32(observation: &[f64]) -> Vec<f32> {
    observation.iter().map(|&x| x as f32).collect()
}
