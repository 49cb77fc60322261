//! BEAR-QL, bootstrapping error accumulation reduction (Kumar et al. 2019), a baseline of the
//! paper's §7.2 (the authors' code): a tanh-Gaussian actor constrained to the support of the data
//! by the maximum mean discrepancy to a VAE model of the logged actions,
//!
//! `J = mean_b [-min_k Q_k(s_b, a_b) + lambda MMD_b]`, `lambda = exp(log_lambda)`,
//!
//! with `MMD_b` the Laplacian-kernel MMD (sigma 10) between 5 pre-tanh actor samples and 5
//! pre-tanh VAE samples at `s_b`; for the first 20,000 steps only the MMD term is trained. The
//! Lagrange multiplier ascends `mean_b lambda (MMD_b - epsilon)` (epsilon 0.05) in log space,
//! clipped to [-5, 10]. Two Q heads on bootstrap resamples are regressed to the soft clipped
//! double-Q target of [`super::q_critics`] over 10 target-actor samples; the policy acts by the
//! best of 10 actor samples ranked by the first head.
//!
//! As in BEAR's code, the actor's samples inside the MMD have their noise clipped to
//! [-0.5, 0.5]; the multiplier starts at `log_lambda = 0` (BEAR draws it from N(0, 1)).

use rand::Rng;

use super::concat_rows;
use super::ensemble::bootstrap_weights;
use super::mlp::{polyak, Mlp, MlpTape};
use super::q_critics::{
    head_action_gradient, max_over_candidates, ConstrainedBaselineConfig, QCritics, CLIPPED_DOUBLE_Q_LAMBDA,
};
use super::standard_normal;
use super::tanh_gaussian::{clamp_log_std, sample};
use super::transitions::Transitions;
use super::vae::{decode_pre_tanh, latent_sample, VaeBc};
use crate::rl::adam::Adam;

/// BEAR-QL's hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct BearConfig {
    pub shared: ConstrainedBaselineConfig,
    /// Samples per state on each side of the MMD.
    pub mmd_samples: usize,
    pub mmd_sigma: f32,
    /// `epsilon`, the MMD threshold.
    pub mmd_threshold: f32,
    pub log_lagrange_bounds: (f32, f32),
    pub lagrange_learning_rate: f32,
    /// Steps that train the actor on the MMD alone.
    pub warm_start: u64,
}

impl Default for BearConfig {
    fn default() -> Self {
        BearConfig {
            shared: ConstrainedBaselineConfig::default(),
            mmd_samples: 5,
            mmd_sigma: 10.0,
            mmd_threshold: 0.05,
            log_lagrange_bounds: (-5.0, 10.0),
            lagrange_learning_rate: 1e-3,
            warm_start: 20_000,
        }
    }
}

/// One step's losses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BearLosses {
    pub critic: f32,
    pub actor: f32,
    pub mmd: f32,
    pub log_lagrange: f32,
}

/// The trainer.
#[derive(Debug, Clone)]
pub struct Bear {
    pub config: BearConfig,
    pub observation_dim: usize,
    pub action_dim: usize,
    /// Outputs `[means (A), raw log stds (A)]`.
    pub actor: Mlp,
    pub actor_target: Mlp,
    pub(crate) actor_opt: Adam<f32>,
    pub vae: VaeBc,
    pub critics: QCritics,
    /// `[log lambda]` (one number, in the shape the optimiser and the checkpoint take).
    pub log_lagrange: Vec<f32>,
    pub(crate) lagrange_opt: Adam<f32>,
    /// Training steps taken.
    pub steps: u64,
    batch: Transitions,
}

fn row(v: &[f32], i: usize, dim: usize) -> &[f32] {
    &v[i * dim..(i + 1) * dim]
}

/// `MMD(x, y) = sqrt(mean k(x, x') + mean k(y, y') - 2 mean k(x, y) + 1e-6)` with the Laplacian
/// kernel `k(x, y) = exp(-sum_d |x_d - y_d| / (2 sigma))` between two sets of `dim`-vectors,
/// and its gradient with respect to each `y` (same layout as `y`).
pub fn laplacian_mmd(x: &[f32], y: &[f32], dim: usize, sigma: f32) -> (f32, Vec<f32>) {
    let (nx, ny) = (x.len() / dim, y.len() / dim);
    let kernel =
        |a: &[f32], b: &[f32]| (-a.iter().zip(b).map(|(p, q)| (p - q).abs()).sum::<f32>() / (2.0 * sigma)).exp();
    let mean_kernel = |a: &[f32], na: usize, b: &[f32], nb: usize| {
        let mut total = 0.0;
        for i in 0..na {
            for j in 0..nb {
                total += kernel(row(a, i, dim), row(b, j, dim));
            }
        }
        total / (na * nb) as f32
    };
    let squared = mean_kernel(x, nx, x, nx) + mean_kernel(y, ny, y, ny) - 2.0 * mean_kernel(x, nx, y, ny) + 1e-6;
    let mmd = squared.sqrt();
    // d k(a, b) / d a_d = -k sign(a_d - b_d) / (2 sigma); y_j appears twice in the y-y mean.
    let mut grad = vec![0.0f32; y.len()];
    for j in 0..ny {
        let yj = row(y, j, dim);
        for (others, n_others, weight) in [(y, ny, 2.0 / (ny * ny) as f32), (x, nx, -2.0 / (nx * ny) as f32)] {
            for i in 0..n_others {
                let o = row(others, i, dim);
                let k = kernel(yj, o);
                for d in 0..dim {
                    let sign = (yj[d] - o[d]).signum() * f32::from(yj[d] != o[d]);
                    grad[j * dim + d] += weight * -k * sign / (2.0 * sigma) / (2.0 * mmd);
                }
            }
        }
    }
    (mmd, grad)
}

/// The actor's loss for actor noise `eps` (`batch x N x A`, the first of the N samples also
/// feeds the Q term) against VAE samples `behaviour` (pre-tanh, `batch x N' x A`), and its
/// gradient with respect to the actor's parameters; returns `(loss, mean MMD)`. Without
/// `with_q` only `lambda MMD` is trained (the warm start).
#[allow(clippy::too_many_arguments)]
pub fn bear_actor_loss_gradient(
    actor: &Mlp,
    critics: &[Mlp],
    obs: &[f32],
    eps: &[f32],
    behaviour: &[f32],
    lagrange: f32,
    sigma: f32,
    with_q: bool,
    grad: &mut Vec<f32>,
) -> (f32, f32) {
    let od = actor.sizes[0];
    let ad = actor.sizes[actor.sizes.len() - 1] / 2;
    let rows = obs.len() / od;
    let n = eps.len() / (rows * ad);
    let n_b = behaviour.len() / (rows * ad);
    let mut tape = MlpTape::default();
    let out = actor.forward(obs, rows, &mut tape).to_vec();
    let mut d_out = vec![0.0f32; rows * 2 * ad];
    let (mut loss, mut mmd_total) = (0.0f32, 0.0f32);
    let scale = 1.0 / rows as f32;
    // The Q term at the first sample's squashed action.
    let mut first = Vec::with_capacity(rows * ad);
    for b in 0..rows {
        for j in 0..ad {
            let (ls, _) = clamp_log_std(out[b * 2 * ad + ad + j]);
            first.push(sample(out[b * 2 * ad + j], ls, eps[(b * n) * ad + j]).action);
        }
    }
    let mut dq_da = vec![0.0f32; rows * ad];
    if with_q {
        let mut sa = Vec::with_capacity(rows * (od + ad));
        concat_rows(&mut sa, obs, od, &first, ad);
        let heads: Vec<(Vec<f32>, Vec<f32>)> = critics
            .iter()
            .map(|h| head_action_gradient(h, &sa, rows, od, ad))
            .collect();
        for b in 0..rows {
            let k = (0..heads.len()).fold(0, |m, k| if heads[k].0[b] < heads[m].0[b] { k } else { m });
            loss -= heads[k].0[b] * scale;
            dq_da[b * ad..(b + 1) * ad].copy_from_slice(&heads[k].1[b * ad..(b + 1) * ad]);
        }
    }
    for b in 0..rows {
        let y: Vec<f32> = (0..n * ad)
            .map(|i| {
                let j = i % ad;
                let (ls, _) = clamp_log_std(out[b * 2 * ad + ad + j]);
                out[b * 2 * ad + j] + ls.exp() * eps[b * n * ad + i]
            })
            .collect();
        let (mmd, dmmd_dy) = laplacian_mmd(&behaviour[b * n_b * ad..(b + 1) * n_b * ad], &y, ad, sigma);
        mmd_total += mmd * scale;
        loss += lagrange * mmd * scale;
        for j in 0..ad {
            let (ls, passes) = clamp_log_std(out[b * 2 * ad + ad + j]);
            // d a / d u of the first sample, whose action feeds the Q term.
            let da_du = 1.0 - first[b * ad + j] * first[b * ad + j];
            // d loss / d u of each sample; u = m + exp(ls) eps, so d u / d m = 1, d u / d ls = u - m.
            let (mut dm, mut dls) = (0.0, 0.0);
            for i in 0..n {
                let du = lagrange * dmmd_dy[i * ad + j] - if i == 0 { dq_da[b * ad + j] * da_du } else { 0.0 };
                dm += du;
                dls += du * ls.exp() * eps[b * n * ad + i * ad + j];
            }
            d_out[b * 2 * ad + j] = dm * scale;
            if passes {
                d_out[b * 2 * ad + ad + j] = dls * scale;
            }
        }
    }
    grad.resize(actor.params.len(), 0.0);
    actor.backward(&mut tape, &d_out, grad, false);
    (loss, mmd_total)
}

impl Bear {
    pub fn new(observation_dim: usize, action_dim: usize, config: BearConfig, rng: &mut impl Rng) -> Bear {
        let (od, ad, c) = (observation_dim, action_dim, &config.shared);
        let h = c.hidden;
        let actor = Mlp::new(&[od, h, h, 2 * ad], rng);
        let vae = VaeBc::new(od, ad, c.vae_hidden, c.learning_rate, rng);
        let critics = QCritics::new(c.heads, od, ad, h, c.learning_rate, rng);
        Bear {
            actor_opt: Adam::new(actor.params.len(), c.learning_rate),
            actor_target: actor.clone(),
            actor,
            vae,
            critics,
            log_lagrange: vec![0.0],
            lagrange_opt: Adam::new(1, config.lagrange_learning_rate),
            steps: 0,
            observation_dim: od,
            action_dim: ad,
            config,
            batch: Transitions::default(),
        }
    }

    /// One training step on a batch drawn from `data`: the VAE, the critics, the actor, the
    /// Lagrange multiplier, then the Polyak targets.
    pub fn step(&mut self, data: &Transitions, rng: &mut impl Rng) -> BearLosses {
        let (od, ad, c) = (self.observation_dim, self.action_dim, self.config.clone());
        let mut batch = std::mem::take(&mut self.batch);
        data.sample_into(c.shared.batch, rng, &mut batch);
        let b = batch.rewards.len();
        self.vae.train_step(&batch.observations, &batch.actions, rng);
        // Critics: 10 target-actor samples at s'.
        let rows = b * c.shared.candidates;
        let repeated: Vec<f32> = batch
            .next_observations
            .chunks(od)
            .flat_map(|o| o.repeat(c.shared.candidates))
            .collect();
        let out = self.actor_target.predict(&repeated, rows);
        let next_actions: Vec<f32> = (0..rows * ad)
            .map(|i| {
                let (r, j) = (i / ad, i % ad);
                let ls = clamp_log_std(out[r * 2 * ad + ad + j]).0;
                sample(out[r * 2 * ad + j], ls, standard_normal(rng)).action
            })
            .collect();
        let mut sa = Vec::new();
        concat_rows(&mut sa, &repeated, od, &next_actions, ad);
        let values = self.critics.soft_clipped_target(&sa, rows, CLIPPED_DOUBLE_Q_LAMBDA);
        let best = max_over_candidates(&values, c.shared.candidates);
        let y: Vec<f32> = (0..b)
            .map(|i| batch.rewards[i] + c.shared.gamma * (1.0 - batch.terminals[i]) * best[i])
            .collect();
        concat_rows(&mut sa, &batch.observations, od, &batch.actions, ad);
        let weights = bootstrap_weights(b, self.critics.q.len(), rng);
        let mut grad = Vec::new();
        let critic = self.critics.q.regression_step(&sa, &y, &weights);
        // Actor against VAE samples (pre-tanh, latent clipped) at s.
        let n = c.mmd_samples;
        let obs_rep: Vec<f32> = batch.observations.chunks(od).flat_map(|o| o.repeat(n)).collect();
        let z = latent_sample(b * n * self.vae.latent_dim, rng);
        let behaviour = decode_pre_tanh(&self.vae.decoder, &obs_rep, &z, b * n);
        let eps: Vec<f32> = (0..b * n * ad).map(|_| standard_normal(rng).clamp(-0.5, 0.5)).collect();
        let lagrange = self.log_lagrange[0].exp();
        let with_q = self.steps >= c.warm_start;
        let (actor, mmd) = bear_actor_loss_gradient(
            &self.actor,
            &self.critics.q.heads,
            &batch.observations,
            &eps,
            &behaviour,
            lagrange,
            c.mmd_sigma,
            with_q,
            &mut grad,
        );
        self.actor_opt.descend(&mut self.actor.params, &grad);
        // Ascent on lambda (MMD - epsilon) in log lambda: descend its negative.
        let lagrange_grad = [-lagrange * (mmd - c.mmd_threshold)];
        self.lagrange_opt.descend(&mut self.log_lagrange, &lagrange_grad);
        self.log_lagrange[0] = self.log_lagrange[0].clamp(c.log_lagrange_bounds.0, c.log_lagrange_bounds.1);
        self.critics.polyak(c.shared.tau);
        polyak(&mut self.actor_target, &self.actor, c.shared.tau);
        self.steps += 1;
        self.batch = batch;
        BearLosses {
            critic,
            actor,
            mmd,
            log_lagrange: self.log_lagrange[0],
        }
    }
}
