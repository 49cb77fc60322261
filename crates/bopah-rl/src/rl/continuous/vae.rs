//! VAE behaviour cloning (the VAE-BC baseline of §7.2, BCQ's generative model): an encoder
//! `q(z | s, a) = N(m(s, a), exp(ls(s, a)))` and a decoder `a_hat = tanh(D(s, z))`, trained on
//! `mean (a_hat - a)^2 + 0.5 KL(q || N(0, I))` (the authors' code: latent `2 * action_dim`, log std
//! clamped to [-4, 15]); the policy decodes `z ~ N(0, I)` clipped to [-0.5, 0.5] (`z = 0` for
//! the mean action).

use rand::Rng;

use super::mlp::{Mlp, MlpTape};
use super::standard_normal;
use crate::rl::adam::Adam;

/// Clamp range of the encoder's log standard deviation.
pub const VAE_LOG_STD: (f32, f32) = (-4.0, 15.0);
/// Weight of the KL term.
pub const VAE_KL_WEIGHT: f32 = 0.5;
/// The decoder's latent clip at action time.
pub const VAE_LATENT_CLIP: f32 = 0.5;

/// Encoder and decoder with their optimisers.
#[derive(Debug, Clone)]
pub struct VaeBc {
    pub observation_dim: usize,
    pub action_dim: usize,
    pub latent_dim: usize,
    /// `[s, a] -> [means (L), raw log stds (L)]`.
    pub encoder: Mlp,
    /// `[s, z] -> pre-tanh action (A)`.
    pub decoder: Mlp,
    pub encoder_opt: Adam<f32>,
    pub decoder_opt: Adam<f32>,
    /// The last step's gradients, kept so a step allocates (and zeroes) none.
    gradients: (Vec<f32>, Vec<f32>),
}

/// One step's losses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VaeLosses {
    pub reconstruction: f32,
    pub kl: f32,
}

impl VaeBc {
    pub fn new(
        observation_dim: usize,
        action_dim: usize,
        hidden: usize,
        learning_rate: f32,
        rng: &mut impl Rng,
    ) -> Self {
        let (od, ad) = (observation_dim, action_dim);
        let latent = 2 * ad;
        let encoder = Mlp::new(&[od + ad, hidden, hidden, 2 * latent], rng);
        let decoder = Mlp::new(&[od + latent, hidden, hidden, ad], rng);
        let opt = |n: usize| Adam::new(n, learning_rate);
        VaeBc {
            observation_dim: od,
            action_dim: ad,
            latent_dim: latent,
            encoder_opt: opt(encoder.params.len()),
            decoder_opt: opt(decoder.params.len()),
            encoder,
            decoder,
            gradients: Default::default(),
        }
    }

    /// The loss for noise `eps` (`batch x L`) and its gradients with respect to the encoder's
    /// and the decoder's parameters (written over whatever the buffers held).
    pub fn loss_gradient(
        &self,
        obs: &[f32],
        actions: &[f32],
        eps: &[f32],
        encoder_grad: &mut Vec<f32>,
        decoder_grad: &mut Vec<f32>,
    ) -> VaeLosses {
        let (od, ad, l) = (self.observation_dim, self.action_dim, self.latent_dim);
        let b = obs.len() / od;
        let mut sa = Vec::with_capacity(b * (od + ad));
        for (s, a) in obs.chunks(od).zip(actions.chunks(ad)) {
            sa.extend_from_slice(s);
            sa.extend_from_slice(a);
        }
        let mut etape = MlpTape::default();
        let enc = self.encoder.forward(&sa, b, &mut etape).to_vec();
        let mut sz = Vec::with_capacity(b * (od + l));
        let mut log_stds = Vec::with_capacity(b * l);
        for i in 0..b {
            sz.extend_from_slice(&obs[i * od..(i + 1) * od]);
            for k in 0..l {
                let (m, raw) = (enc[i * 2 * l + k], enc[i * 2 * l + l + k]);
                let ls = raw.clamp(VAE_LOG_STD.0, VAE_LOG_STD.1);
                log_stds.push((ls, (VAE_LOG_STD.0..=VAE_LOG_STD.1).contains(&raw)));
                sz.push(m + ls.exp() * eps[i * l + k]);
            }
        }
        let mut dtape = MlpTape::default();
        let out = self.decoder.forward(&sz, b, &mut dtape).to_vec();
        let n_rec = (b * ad) as f32;
        let mut reconstruction = 0.0;
        let d_out: Vec<f32> = out
            .iter()
            .zip(actions)
            .map(|(u, a)| {
                let a_hat = u.tanh();
                reconstruction += (a_hat - a) * (a_hat - a) / n_rec;
                2.0 * (a_hat - a) / n_rec * (1.0 - a_hat * a_hat)
            })
            .collect();
        decoder_grad.resize(self.decoder.params.len(), 0.0);
        self.decoder.backward(&mut dtape, &d_out, decoder_grad, true);
        // Through z = m + exp(ls) eps, plus the KL's own derivatives (mean over batch and latent).
        let n_kl = (b * l) as f32;
        let mut kl = 0.0;
        let mut d_enc = vec![0.0f32; b * 2 * l];
        for i in 0..b {
            for k in 0..l {
                let m = enc[i * 2 * l + k];
                let (ls, passes) = log_stds[i * l + k];
                let dz = dtape.input_grad[i * (od + l) + od + k];
                kl += -0.5 * (1.0 + 2.0 * ls - m * m - (2.0 * ls).exp()) / n_kl;
                d_enc[i * 2 * l + k] = dz + VAE_KL_WEIGHT * m / n_kl;
                if passes {
                    d_enc[i * 2 * l + l + k] =
                        dz * ls.exp() * eps[i * l + k] + VAE_KL_WEIGHT * ((2.0 * ls).exp() - 1.0) / n_kl;
                }
            }
        }
        encoder_grad.resize(self.encoder.params.len(), 0.0);
        self.encoder.backward(&mut etape, &d_enc, encoder_grad, false);
        VaeLosses { reconstruction, kl }
    }

    /// One Adam step on a batch (actions in (-1, 1)).
    pub fn train_step(&mut self, obs: &[f32], actions: &[f32], rng: &mut impl Rng) -> VaeLosses {
        let b = obs.len() / self.observation_dim;
        let eps: Vec<f32> = (0..b * self.latent_dim).map(|_| standard_normal(rng)).collect();
        let (mut ge, mut gd) = std::mem::take(&mut self.gradients);
        let losses = self.loss_gradient(obs, actions, &eps, &mut ge, &mut gd);
        self.encoder_opt.descend(&mut self.encoder.params, &ge);
        self.decoder_opt.descend(&mut self.decoder.params, &gd);
        self.gradients = (ge, gd);
        losses
    }
}

/// The decoder's pre-tanh outputs (`rows x A`) at `[s, z]` for observation rows `obs` and
/// latent rows `z`.
pub fn decode_pre_tanh(decoder: &Mlp, obs: &[f32], z: &[f32], rows: usize) -> Vec<f32> {
    let (od, l) = (obs.len() / rows, z.len() / rows);
    let mut x = Vec::with_capacity(rows * (od + l));
    super::concat_rows(&mut x, obs, od, z, l);
    decoder.predict(&x, rows)
}

/// The decoder as a policy: `a = tanh(D(s, z))` with `z` given.
pub fn decode(decoder: &Mlp, obs: &[f32], z: &[f32]) -> Vec<f32> {
    decode_pre_tanh(decoder, obs, z, 1).iter().map(|u| u.tanh()).collect()
}

/// A latent draw for acting: `N(0, I)` clipped to [-0.5, 0.5] (`latent_dim` numbers per row;
/// pass `rows * latent_dim` for several rows).
pub fn latent_sample(latent_dim: usize, rng: &mut impl Rng) -> Vec<f32> {
    (0..latent_dim)
        .map(|_| standard_normal(rng).clamp(-VAE_LATENT_CLIP, VAE_LATENT_CLIP))
        .collect()
}
