//! The behaviour model `mu_hat(a|s)` of KLAC / AC-BOPAH (paper §6.2): a tanh-Gaussian MLP fitted
//! by maximum likelihood to the logged actions, `atanh(clip(a, 1 - 1e-6))` being the pre-tanh
//! sample (the reference's recipe). Its log-density is what the KL terms of eq. 11 compare the
//! policy with.

use rand::Rng;

use super::mlp::{Mlp, MlpTape};
use super::tanh_gaussian::{clamp_log_std, log_prob_of};
use crate::rl::adam::Adam;

/// The fitted behaviour policy.
#[derive(Debug, Clone)]
pub struct BehaviourModel {
    pub observation_dim: usize,
    pub action_dim: usize,
    /// Outputs `[means (A), raw log stds (A)]`.
    pub net: Mlp,
    pub(crate) opt: Adam<f32>,
    tape: MlpTape,
}

impl BehaviourModel {
    pub fn new(
        observation_dim: usize,
        action_dim: usize,
        hidden: usize,
        learning_rate: f32,
        rng: &mut impl Rng,
    ) -> Self {
        let net = Mlp::new(&[observation_dim, hidden, hidden, 2 * action_dim], rng);
        let opt = Adam::new(net.params.len(), learning_rate);
        BehaviourModel {
            observation_dim,
            action_dim,
            net,
            opt,
            tape: MlpTape::default(),
        }
    }

    /// Mean negative log-likelihood of `actions` (in (-1, 1), `batch x A`) given `obs`
    /// (`batch x O`), and its gradient with respect to the network's parameters.
    pub fn nll_gradient(&mut self, obs: &[f32], actions: &[f32], grad: &mut Vec<f32>) -> f32 {
        let (od, ad) = (self.observation_dim, self.action_dim);
        let b = obs.len() / od;
        let out = self.net.forward(obs, b, &mut self.tape).to_vec();
        let mut d_out = vec![0.0f32; b * 2 * ad];
        let mut nll = 0.0;
        for r in 0..b {
            for j in 0..ad {
                let m = out[r * 2 * ad + j];
                let (ls, passes) = clamp_log_std(out[r * 2 * ad + ad + j]);
                let a = actions[r * ad + j];
                nll -= log_prob_of(m, ls, a) / b as f32;
                let u = a.clamp(-1.0 + 1e-6, 1.0 - 1e-6).atanh();
                let z = (u - m) / ls.exp();
                // d(-log N(u; m, e^ls)) / dm = -z / s, / dls = 1 - z^2.
                d_out[r * 2 * ad + j] = -z / ls.exp() / b as f32;
                if passes {
                    d_out[r * 2 * ad + ad + j] = (1.0 - z * z) / b as f32;
                }
            }
        }
        grad.resize(self.net.params.len(), 0.0);
        self.net.backward(&mut self.tape, &d_out, grad, false);
        nll
    }

    /// One maximum-likelihood step on a batch; returns the batch's NLL.
    pub fn train_step(&mut self, obs: &[f32], actions: &[f32], grad: &mut Vec<f32>) -> f32 {
        let nll = self.nll_gradient(obs, actions, grad);
        self.opt.descend(&mut self.net.params, grad);
        nll
    }

    /// `log mu_hat(a|s)` of one observation and action.
    pub fn log_prob(&self, obs: &[f32], action: &[f32]) -> f32 {
        let mut tape = MlpTape::default();
        let out = self.net.forward(obs, 1, &mut tape);
        let ad = self.action_dim;
        (0..ad)
            .map(|j| log_prob_of(out[j], clamp_log_std(out[ad + j]).0, action[j]))
            .sum()
    }
}
