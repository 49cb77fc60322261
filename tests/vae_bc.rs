//! VAE-BC: the loss and its gradients (encoder through the reparameterisation, decoder) against
//! a direct computation and finite differences, and the decoder learning a state-dependent
//! action.

#![allow(clippy::needless_range_loop)]

use bopah::rl::continuous::mlp::MlpTape;
use bopah::rl::continuous::standard_normal;
use bopah::rl::continuous::vae::{decode, VaeBc, VAE_KL_WEIGHT};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn gaussian(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| standard_normal(rng)).collect()
}

#[test]
fn the_vae_loss_and_its_gradients_match_a_direct_computation_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (od, ad, b) = (3, 2, 6);
    let mut vae = VaeBc::new(od, ad, 10, 1e-3, &mut rng);
    let obs = gaussian(b * od, &mut rng);
    let actions: Vec<f32> = gaussian(b * ad, &mut rng).iter().map(|x| (0.5 * x).tanh()).collect();
    let eps = gaussian(b * vae.latent_dim, &mut rng);
    let (mut ge, mut gd) = (Vec::new(), Vec::new());
    let losses = vae.loss_gradient(&obs, &actions, &eps, &mut ge, &mut gd);
    // Buffers holding an earlier step's numbers are overwritten, not added to (a step reuses them).
    let (mut stale_e, mut stale_d) = (vec![7.0f32; ge.len()], vec![-3.0f32; gd.len()]);
    vae.loss_gradient(&obs, &actions, &eps, &mut stale_e, &mut stale_d);
    assert_eq!((&stale_e, &stale_d), (&ge, &gd));
    // Direct: encode, reparameterise, decode.
    let l = vae.latent_dim;
    let (mut rec, mut kl) = (0.0f32, 0.0f32);
    for i in 0..b {
        let mut sa = obs[i * od..(i + 1) * od].to_vec();
        sa.extend_from_slice(&actions[i * ad..(i + 1) * ad]);
        let enc = vae.encoder.forward(&sa, 1, &mut MlpTape::default()).to_vec();
        let z: Vec<f32> = (0..l)
            .map(|k| enc[k] + enc[l + k].clamp(-4.0, 15.0).exp() * eps[i * l + k])
            .collect();
        let a_hat = decode(&vae.decoder, &obs[i * od..(i + 1) * od], &z);
        for j in 0..ad {
            rec += (a_hat[j] - actions[i * ad + j]).powi(2) / (b * ad) as f32;
        }
        for k in 0..l {
            let ls = enc[l + k].clamp(-4.0, 15.0);
            kl += -0.5 * (1.0 + 2.0 * ls - enc[k] * enc[k] - (2.0 * ls).exp()) / (b * l) as f32;
        }
    }
    assert!((losses.reconstruction - rec).abs() < 1e-5 && (losses.kl - kl).abs() < 1e-5);
    let total = |v: &VaeBc| {
        let l = v.loss_gradient(&obs, &actions, &eps, &mut Vec::new(), &mut Vec::new());
        l.reconstruction + VAE_KL_WEIGHT * l.kl
    };
    for part in ["encoder", "decoder"] {
        let grad = if part == "encoder" { &ge } else { &gd };
        let n = if part == "encoder" {
            vae.encoder.params.len()
        } else {
            vae.decoder.params.len()
        };
        let mut errors = Vec::new();
        for i in 0..n {
            let base = if part == "encoder" {
                vae.encoder.params[i]
            } else {
                vae.decoder.params[i]
            };
            let mut at = |d: f32| {
                if part == "encoder" {
                    vae.encoder.params[i] = base + d;
                } else {
                    vae.decoder.params[i] = base + d;
                }
                total(&vae)
            };
            let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
            if part == "encoder" {
                vae.encoder.params[i] = base;
            } else {
                vae.decoder.params[i] = base;
            }
            errors.push((fd - grad[i]).abs() / (1e-2 + grad[i].abs()));
        }
        errors.sort_by(f32::total_cmp);
        let p95 = errors[errors.len() * 95 / 100];
        assert!(p95 < 2e-2, "{part}: 95th percentile relative error {p95}");
        assert!(
            grad.iter().any(|g| g.abs() > 1e-3),
            "{part}: a gradient that is not all zero"
        );
    }
}

#[test]
fn the_decoder_learns_a_state_dependent_action() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let mut vae = VaeBc::new(2, 1, 32, 3e-3, &mut rng);
    let target = |s: &[f32]| (0.8 * s[0]).tanh() * 0.9;
    let first = {
        let s = gaussian(64 * 2, &mut rng);
        let a: Vec<f32> = s.chunks(2).map(target).collect();
        vae.train_step(&s, &a, &mut rng).reconstruction
    };
    for _ in 0..1500 {
        let s = gaussian(64 * 2, &mut rng);
        let a: Vec<f32> = s.chunks(2).map(target).collect();
        vae.train_step(&s, &a, &mut rng);
    }
    for s in [[1.0f32, 0.0], [-1.0, 0.5], [0.2, -1.0]] {
        let a = decode(&vae.decoder, &s, &[0.0, 0.0])[0];
        assert!(
            (a - target(&s)).abs() < 0.1,
            "decode({s:?}) = {a}, target {}",
            target(&s)
        );
    }
    assert!(first > 0.01, "{first}");
}
