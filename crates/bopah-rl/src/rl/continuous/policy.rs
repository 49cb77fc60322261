//! A trained continuous policy as it is served, with the observation standardisation and action
//! scale it was trained with: the actor's tanh-Gaussian head (§6.2; `a = max_action * tanh(u)`,
//! `u ~ N(m(s), exp(ls(s)))`), or VAE-BC's decoder (`a = max_action * tanh(D(s, z))`, `z` a
//! clipped standard normal, 0 for the mean; no density). BCQ and BEAR add a candidate ranking:
//! their policy draws 10 actions from that sampler (BCQ moves each by its perturbation
//! network), and returns the one their first Q head values highest. KLAC and AC-BOPAH carry one
//! too, as the authors' code acts: 10 draws from pi ranked by the mean of the reward critic's
//! Q heads; for them it is a second yardstick ([`ContinuousPolicy::best_of_n`]), not the
//! sampling rule.

use rand::Rng;

use super::bcq::perturbed_actions;
use super::mlp::{Mlp, MlpTape};
use super::q_critics::argmax_over_candidates;
use super::tanh_gaussian::{clamp_log_std, log_prob_of, sample as squashed_sample};
use super::vae::{decode, decode_pre_tanh, latent_sample};
use super::{concat_rows, standard_normal};

/// Observation standardisation `(s - mean) / std` (the authors' code: train mean, std + 1e-3).
#[derive(Debug, Clone, PartialEq)]
pub struct Standardiser {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Standardiser {
    /// Mean and (population) std + 1e-3 of `rows` (`n x dim`).
    pub fn fit(rows: &[f32], dim: usize) -> Standardiser {
        let n = (rows.len() / dim).max(1) as f64;
        let mut mean = vec![0.0f64; dim];
        for r in rows.chunks(dim) {
            for (m, &x) in mean.iter_mut().zip(r) {
                *m += f64::from(x) / n;
            }
        }
        let mut var = vec![0.0f64; dim];
        for r in rows.chunks(dim) {
            for ((v, &x), m) in var.iter_mut().zip(r).zip(&mean) {
                *v += (f64::from(x) - m).powi(2) / n;
            }
        }
        Standardiser {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var.iter().map(|&v| (v.sqrt() + 1e-3) as f32).collect(),
        }
    }

    pub fn apply(&self, s: &[f32]) -> Vec<f32> {
        s.iter()
            .zip(&self.mean)
            .zip(&self.std)
            .map(|((x, m), d)| (x - m) / d)
            .collect()
    }

    /// Standardise every row of `rows` in place.
    pub fn apply_rows(&self, rows: &mut [f32]) {
        let dim = self.mean.len();
        for r in rows.chunks_mut(dim) {
            for ((x, m), d) in r.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / d;
            }
        }
    }
}

/// What one query returns per state.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousAction {
    /// In environment units.
    pub action: Vec<f32>,
    /// `log pi(a|s)` of the returned action, in the policy's (-1, 1) units: the tanh-Gaussian
    /// density with its squashing correction (none for a VAE decoder).
    pub log_prob: Option<f32>,
    /// The pre-tanh Gaussian (none for a VAE decoder).
    pub mean: Option<Vec<f32>>,
    pub std: Option<Vec<f32>>,
}

/// What the network computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyHead {
    /// Outputs `[means (A), raw log stds (A)]`.
    TanhGaussian,
    /// Takes `[s, z]`, outputs the pre-tanh action.
    VaeDecoder { latent_dim: usize },
}

/// Whether a ranking is how the policy acts or a second way to act.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RankingRule {
    /// BCQ, BEAR: sampling from the policy is the best of its candidates.
    PolicyOwn,
    /// KLAC, AC-BOPAH: sampling draws from pi; the ranking answers `best-of-n` queries.
    BestOfN,
}

/// Best-of-N action selection.
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateRanking {
    /// `Q(s, a)` on `[standardised s, a in (-1, 1)]`.
    pub critic: Mlp,
    /// More Q heads of the same shape: candidates are ranked by the mean over `critic` and
    /// these (KLAC, AC-BOPAH: the reward critic's heads; empty for BCQ and BEAR).
    pub more_critics: Vec<Mlp>,
    pub candidates: usize,
    /// BCQ's `(f, Phi)`: each candidate becomes `clip(a + Phi tanh(f(s, a)), -1, 1)`.
    pub perturbation: Option<(Mlp, f32)>,
    pub rule: RankingRule,
}

/// A servable policy.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousPolicy {
    pub actor: Mlp,
    pub head: PolicyHead,
    pub observations: Standardiser,
    pub max_action: f32,
    pub ranking: Option<CandidateRanking>,
}

impl ContinuousPolicy {
    pub fn observation_dim(&self) -> usize {
        match self.head {
            PolicyHead::TanhGaussian => self.actor.sizes[0],
            PolicyHead::VaeDecoder { latent_dim } => self.actor.sizes[0] - latent_dim,
        }
    }

    pub fn action_dim(&self) -> usize {
        let out = self.actor.sizes[self.actor.sizes.len() - 1];
        match self.head {
            PolicyHead::TanhGaussian => out / 2,
            PolicyHead::VaeDecoder { .. } => out,
        }
    }

    /// The pre-tanh Gaussian at a raw observation: (means, log stds).
    pub fn gaussian(&self, observation: &[f32]) -> (Vec<f32>, Vec<f32>) {
        self.gaussian_at(&self.observations.apply(observation))
    }

    /// The pre-tanh Gaussian at a standardised observation.
    fn gaussian_at(&self, obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let ad = self.action_dim();
        let out = self.actor.predict(obs, 1);
        (
            out[..ad].to_vec(),
            out[ad..].iter().map(|&r| clamp_log_std(r).0).collect(),
        )
    }

    /// An action with its log-probability and the Gaussian: without a ranking, the mean action
    /// `max_action * tanh(m)` (`sample = false`) or a sample; with one (BCQ, BEAR), `sample`
    /// is the algorithm's own rule (the best of its candidates) and `mean` the sampler's
    /// deterministic action (BCQ: perturbed). Ranked and perturbed actions have no density.
    pub fn act(&self, observation: &[f32], sample: bool, rng: &mut impl Rng) -> ContinuousAction {
        let obs = self.observations.apply(observation);
        let mut answer = match &self.ranking {
            Some(ranking) if sample && ranking.rule == RankingRule::PolicyOwn => {
                let best = self.best_candidate(ranking, &obs, rng);
                ContinuousAction {
                    action: best,
                    log_prob: None,
                    ..self.own_action(&obs, false, rng)
                }
            }
            Some(CandidateRanking {
                perturbation: Some((net, phi)),
                ..
            }) => {
                let a = self.own_action(&obs, false, rng);
                let mut sa = Vec::new();
                concat_rows(&mut sa, &obs, obs.len(), &a.action, a.action.len());
                ContinuousAction {
                    action: perturbed_actions(net, &sa, 1, a.action.len(), *phi).0,
                    log_prob: None,
                    ..a
                }
            }
            _ => self.own_action(&obs, sample, rng),
        };
        for a in answer.action.iter_mut() {
            *a *= self.max_action;
        }
        answer
    }

    /// The best of the ranking's candidates at a raw observation, in environment units;
    /// `None` for a policy without a ranking (BC, VAE-BC).
    pub fn best_of_n(&self, observation: &[f32], rng: &mut impl Rng) -> Option<Vec<f32>> {
        let ranking = self.ranking.as_ref()?;
        let obs = self.observations.apply(observation);
        let mut best = self.best_candidate(ranking, &obs, rng);
        for a in best.iter_mut() {
            *a *= self.max_action;
        }
        Some(best)
    }

    /// The deterministic action of the mean yardstick: `max_action * tanh(mean)` (VAE-BC:
    /// `z = 0` decoded; BCQ: that, perturbed; BEAR: its actor's mean).
    pub fn mean_action(&self, observation: &[f32], rng: &mut impl Rng) -> Vec<f32> {
        self.act(observation, false, rng).action
    }

    /// The best of `candidates` draws at a standardised observation, in (-1, 1).
    fn best_candidate(&self, ranking: &CandidateRanking, obs: &[f32], rng: &mut impl Rng) -> Vec<f32> {
        let n = ranking.candidates;
        let (od, ad) = (obs.len(), self.action_dim());
        let repeated = obs.repeat(n);
        // The n draws in one pass: the same noise, in the same order, as n calls of
        // `own_action`.
        let mut actions = match self.head {
            PolicyHead::VaeDecoder { latent_dim } => {
                let z = latent_sample(n * latent_dim, rng);
                decode_pre_tanh(&self.actor, &repeated, &z, n)
                    .iter()
                    .map(|u| u.tanh())
                    .collect()
            }
            PolicyHead::TanhGaussian => {
                let (mean, log_std) = self.gaussian_at(obs);
                (0..n * ad)
                    .map(|i| squashed_sample(mean[i % ad], log_std[i % ad], standard_normal(rng)).action)
                    .collect::<Vec<f32>>()
            }
        };
        let mut sa = Vec::with_capacity(n * (od + ad));
        concat_rows(&mut sa, &repeated, od, &actions, ad);
        if let Some((net, phi)) = &ranking.perturbation {
            actions = perturbed_actions(net, &sa, n, ad, *phi).0;
            concat_rows(&mut sa, &repeated, od, &actions, ad);
        }
        let mut tape = MlpTape::default();
        let mut values = ranking.critic.forward(&sa, n, &mut tape).to_vec();
        if !ranking.more_critics.is_empty() {
            for head in &ranking.more_critics {
                for (v, q) in values.iter_mut().zip(head.forward(&sa, n, &mut tape)) {
                    *v += q;
                }
            }
            let heads = (1 + ranking.more_critics.len()) as f32;
            for v in &mut values {
                *v /= heads;
            }
        }
        let best = argmax_over_candidates(&values, n)[0];
        actions[best * ad..(best + 1) * ad].to_vec()
    }

    /// The sampler's own action at a standardised observation, in (-1, 1).
    fn own_action(&self, obs: &[f32], sample: bool, rng: &mut impl Rng) -> ContinuousAction {
        if let PolicyHead::VaeDecoder { latent_dim } = self.head {
            let z = if sample {
                latent_sample(latent_dim, rng)
            } else {
                vec![0.0; latent_dim]
            };
            return ContinuousAction {
                action: decode(&self.actor, obs, &z),
                log_prob: None,
                mean: None,
                std: None,
            };
        }
        let (mean, log_std) = self.gaussian_at(obs);
        let squashed: Vec<f32> = mean
            .iter()
            .zip(&log_std)
            .map(|(m, ls)| {
                if sample {
                    squashed_sample(*m, *ls, standard_normal(rng)).action
                } else {
                    m.tanh()
                }
            })
            .collect();
        let log_prob = squashed
            .iter()
            .zip(mean.iter().zip(&log_std))
            .map(|(a, (m, ls))| log_prob_of(*m, *ls, *a))
            .sum();
        ContinuousAction {
            action: squashed,
            log_prob: Some(log_prob),
            std: Some(log_std.iter().map(|l| l.exp()).collect()),
            mean: Some(mean),
        }
    }
}
