//! AC-BOPAH's losses with vector KL critics (eq. 14) against finite differences: the vector
//! head loss, the gradient penalty of a vector-output network, and the actor loss with a
//! state-dependent alpha. Finite differences in f32 arithmetic, so compared on the
//! bulk of parameters (95th percentile) as the scalar tests do.

use bopah::rl::continuous::behaviour_model::BehaviourModel;
use bopah::rl::continuous::ensemble::{bootstrap_weights, vector_lower_confidence_bound, Ensemble};
use bopah::rl::continuous::klac::kl_regularised_actor_loss_gradient;
use bopah::rl::continuous::mlp::{Mlp, MlpTape};
use bopah::rl::continuous::standard_normal;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn p95(mut errors: Vec<f32>) -> f32 {
    errors.sort_by(f32::total_cmp);
    errors[errors.len() * 95 / 100]
}

fn gaussian(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| standard_normal(rng)).collect()
}

#[test]
fn vector_head_loss_and_its_gradient_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (batch, heads, outputs) = (6, 3, 4);
    let mut ens = Ensemble::new(heads, &[5, 7, outputs], 1e-2, &mut rng);
    let x = gaussian(batch * 5, &mut rng);
    let y = gaussian(batch * outputs, &mut rng);
    let w = bootstrap_weights(batch, heads, &mut rng);
    let k = 2;
    // The loss against a direct computation from predict().
    let mut grad = Vec::new();
    let loss = ens.head_loss_gradient(k, &x, &y, &w, &mut grad);
    let q = ens.predict(&x, batch);
    let total: f32 = (0..batch).map(|b| w[b * heads + k]).sum();
    let direct: f32 = (0..batch)
        .map(|b| {
            (0..outputs)
                .map(|d| (q[(b * heads + k) * outputs + d] - y[b * outputs + d]).powi(2))
                .sum::<f32>()
                * w[b * heads + k]
                / total
        })
        .sum();
    assert!((loss - direct).abs() < 1e-5 * (1.0 + direct), "{loss} vs {direct}");
    let base = ens.heads[k].params.clone();
    let mut errors = Vec::new();
    for i in 0..base.len() {
        let mut at = |d: f32| {
            ens.heads[k].params[i] = base[i] + d;
            ens.head_loss_gradient(k, &x, &y, &w, &mut Vec::new())
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        ens.heads[k].params[i] = base[i];
        errors.push((fd - grad[i]).abs() / (5e-3 + grad[i].abs()));
    }
    assert!(p95(errors) < 2e-2);
    // LCB per output: mean - std over the heads of each output separately.
    let lcb = vector_lower_confidence_bound(&q, heads, outputs, 1.0);
    for b in 0..batch {
        for d in 0..outputs {
            let v: Vec<f32> = (0..heads).map(|h| q[(b * heads + h) * outputs + d]).collect();
            let mean = v.iter().sum::<f32>() / heads as f32;
            let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / heads as f32).sqrt();
            assert!((lcb[b * outputs + d] - (mean - std)).abs() < 1e-5);
        }
    }
}

#[test]
fn the_gradient_penalty_of_a_vector_output_network_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (batch, d_in, outputs) = (5, 4, 3);
    let mut net = Mlp::new(&[d_in, 9, 9, outputs], &mut rng);
    let x = gaussian(batch * d_in, &mut rng);
    // Threshold below the typical norm so the penalty is active.
    let (coefficient, threshold) = (0.3, 0.2);
    let mut grad = vec![0.0; net.params.len()];
    let mut tape = MlpTape::default();
    let value = net.gradient_penalty(&x, batch, coefficient, threshold, &mut tape, &mut grad);
    // Independently: the input gradient of the sum of outputs by central differences in x.
    let penalty_of = |net: &Mlp| -> f32 {
        let mut total = 0.0;
        for b in 0..batch {
            let mut norm2 = 0.0f64;
            for i in 0..d_in {
                let mut xp = x[b * d_in..(b + 1) * d_in].to_vec();
                let mut xm = xp.clone();
                xp[i] += 1e-2;
                xm[i] -= 1e-2;
                let sum = |v: &[f32]| {
                    net.forward(v, 1, &mut MlpTape::default())
                        .iter()
                        .map(|&o| f64::from(o))
                        .sum::<f64>()
                };
                let g = (sum(&xp) - sum(&xm)) / 2e-2;
                norm2 += g * g;
            }
            let excess = (norm2.sqrt() as f32 - threshold).max(0.0);
            total += coefficient * excess * excess / batch as f32;
        }
        total
    };
    assert!(value > 0.0);
    assert!(
        (value - penalty_of(&net)).abs() < 1e-3 * (1.0 + value),
        "{value} vs {}",
        penalty_of(&net)
    );
    let base = net.params.clone();
    let mut errors = Vec::new();
    for i in 0..base.len() {
        let mut at = |d: f32| {
            net.params[i] = base[i] + d;
            net.gradient_penalty(
                &x,
                batch,
                coefficient,
                threshold,
                &mut MlpTape::default(),
                &mut vec![0.0; base.len()],
            )
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        net.params[i] = base[i];
        errors.push((fd - grad[i]).abs() / (1e-2 + grad[i].abs()));
    }
    assert!(p95(errors) < 3e-2);
}

#[test]
fn the_state_dependent_actor_loss_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (od, ad, b, features) = (3, 2, 6, 4);
    let mut actor = Mlp::new(&[od, 8, 2 * ad], &mut rng);
    let behaviour = BehaviourModel::new(od, ad, 8, 1e-3, &mut rng);
    let reward = Ensemble::new(3, &[od + ad, 8, 1], 1e-3, &mut rng);
    let kl = Ensemble::new(3, &[od + ad, 8, features], 1e-3, &mut rng);
    let obs = gaussian(b * od, &mut rng);
    let eps = gaussian(b * ad, &mut rng);
    let xi = [0.5f32, 2.0, 0.1, 1.2];
    let alpha: Vec<f32> = (0..b).map(|i| 0.3 + 0.4 * i as f32).collect();
    let loss_at = |actor: &Mlp, grad: &mut Vec<f32>| {
        kl_regularised_actor_loss_gradient(actor, &behaviour, &reward, &kl, &xi, &alpha, &obs, &eps, grad)
    };
    let mut grad = Vec::new();
    let loss = loss_at(&actor, &mut grad);
    // The loss against its definition, from the networks' outputs directly.
    let out = actor.forward(&obs, b, &mut MlpTape::default()).to_vec();
    let mu = behaviour.net.forward(&obs, b, &mut MlpTape::default()).to_vec();
    let mut sa = Vec::new();
    let mut kls = vec![0.0f32; b];
    for i in 0..b {
        sa.extend_from_slice(&obs[i * od..(i + 1) * od]);
        for j in 0..ad {
            let (m, ls) = (out[i * 2 * ad + j], out[i * 2 * ad + ad + j].clamp(-20.0, 2.0));
            let (m2, ls2) = (mu[i * 2 * ad + j], mu[i * 2 * ad + ad + j].clamp(-20.0, 2.0));
            sa.push((m + ls.exp() * eps[i * ad + j]).tanh());
            kls[i] += ls2 - ls + ((2.0 * ls).exp() + (m - m2).powi(2)) / (2.0 * (2.0 * ls2).exp()) - 0.5;
        }
    }
    let (qr, qk) = (reward.predict(&sa, b), kl.predict(&sa, b));
    let direct: f32 = (0..b)
        .map(|i| {
            let r = (0..3).map(|h| qr[i * 3 + h]).sum::<f32>() / 3.0;
            let k: f32 = (0..3)
                .map(|h| {
                    (0..features)
                        .map(|d| xi[d] * qk[(i * 3 + h) * features + d])
                        .sum::<f32>()
                })
                .sum::<f32>()
                / 3.0;
            (alpha[i] * kls[i] - k - r) / b as f32
        })
        .sum();
    assert!(
        (loss - direct).abs() < 1e-4 * (1.0 + direct.abs()),
        "{loss} vs {direct}"
    );
    let base = actor.params.clone();
    let mut errors = Vec::new();
    for i in 0..base.len() {
        let mut at = |d: f32| {
            actor.params[i] = base[i] + d;
            loss_at(&actor, &mut Vec::new())
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        actor.params[i] = base[i];
        errors.push((fd - grad[i]).abs() / (1e-2 + grad[i].abs()));
    }
    assert!(p95(errors) < 2e-2);
    assert!(grad.iter().any(|g| g.abs() > 1e-3));
}

#[test]
fn the_total_loss_adds_the_error_of_the_outputs_sum_and_its_gradient_matches_finite_differences() {
    use bopah::rl::continuous::mlp::total_squared_error_gradient;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (batch, heads, outputs) = (6, 3, 4);
    let mut ens = Ensemble::new(heads, &[5, 7, outputs], 1e-2, &mut rng);
    ens.total_loss = true;
    let x = gaussian(batch * 5, &mut rng);
    let y = gaussian(batch * outputs, &mut rng);
    let w = bootstrap_weights(batch, heads, &mut rng);
    let k = 1;
    let mut grad = Vec::new();
    let loss = ens.head_loss_gradient(k, &x, &y, &w, &mut grad);
    let q = ens.predict(&x, batch);
    let total: f32 = (0..batch).map(|b| w[b * heads + k]).sum();
    let direct: f32 = (0..batch)
        .map(|b| {
            let e: Vec<f32> = (0..outputs)
                .map(|d| q[(b * heads + k) * outputs + d] - y[b * outputs + d])
                .collect();
            let sum: f32 = e.iter().sum();
            (e.iter().map(|v| v * v).sum::<f32>() + sum * sum) * w[b * heads + k] / total
        })
        .sum();
    assert!((loss - direct).abs() < 1e-5 * (1.0 + direct), "{loss} vs {direct}");
    let base = ens.heads[k].params.clone();
    let mut errors = Vec::new();
    for i in 0..base.len() {
        let mut at = |d: f32| {
            ens.heads[k].params[i] = base[i] + d;
            ens.head_loss_gradient(k, &x, &y, &w, &mut Vec::new())
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        ens.heads[k].params[i] = base[i];
        errors.push((fd - grad[i]).abs() / (5e-3 + grad[i].abs()));
    }
    assert!(p95(errors) < 2e-2);

    // The V net's total loss: mean over the batch of sum_d e^2 + (sum_d e)^2.
    let net = Mlp::new(&[5, 8, outputs], &mut rng);
    let (mut tape, mut d_out, mut g) = (MlpTape::default(), Vec::new(), vec![0.0; net.params.len()]);
    let loss = total_squared_error_gradient(&net, &x, &y, batch, &mut tape, &mut d_out, &mut g);
    let f = net.forward(&x, batch, &mut MlpTape::default()).to_vec();
    let direct: f32 = f
        .chunks(outputs)
        .zip(y.chunks(outputs))
        .map(|(a, b)| {
            let e: Vec<f32> = a.iter().zip(b).map(|(p, t)| p - t).collect();
            let s: f32 = e.iter().sum();
            e.iter().map(|v| v * v).sum::<f32>() + s * s
        })
        .sum::<f32>()
        / batch as f32;
    assert!((loss - direct).abs() < 1e-5 * (1.0 + direct), "{loss} vs {direct}");
    let mut probe = net.clone();
    let mut errors = Vec::new();
    for (i, (p0, gi)) in net.params.iter().zip(&g).enumerate() {
        let mut at = |d: f32| {
            probe.params[i] = p0 + d;
            let mut gg = vec![0.0; net.params.len()];
            total_squared_error_gradient(&probe, &x, &y, batch, &mut MlpTape::default(), &mut Vec::new(), &mut gg)
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        probe.params[i] = *p0;
        errors.push((fd - gi).abs() / (5e-3 + gi.abs()));
    }
    assert!(p95(errors) < 2e-2);
}

#[test]
fn conservative_head_objective_and_its_gradient_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (batch, heads, outputs, beta) = (6, 3, 4, 0.7);
    let mut ens = Ensemble::new(heads, &[5, 7, outputs], 1e-2, &mut rng);
    let x = gaussian(batch * 5, &mut rng);
    let y = gaussian(batch * outputs, &mut rng);
    let w = bootstrap_weights(batch, heads, &mut rng);
    let x_off = gaussian(batch * 5, &mut rng);
    let k = 2;
    assert!(
        (0..batch).any(|b| w[b * heads + k] == 0.0),
        "a row the head did not draw"
    );
    let mut grad = Vec::new();
    let objective = ens.head_conservative_objective_gradient(k, &x, &y, &w, &x_off, beta, &mut grad);
    // The objective against a direct computation from predict(): the loss plus beta times the
    // bootstrap-weighted gap between the other actions' values and the logged ones'.
    let loss = ens.head_loss_gradient(k, &x, &y, &w, &mut Vec::new());
    let (q, q_off) = (ens.predict(&x, batch), ens.predict(&x_off, batch));
    let total: f32 = (0..batch).map(|b| w[b * heads + k]).sum();
    let gap: f32 = (0..batch)
        .map(|b| {
            (0..outputs)
                .map(|d| q_off[(b * heads + k) * outputs + d] - q[(b * heads + k) * outputs + d])
                .sum::<f32>()
                * w[b * heads + k]
                / total
        })
        .sum();
    let direct = loss + beta * gap;
    assert!(
        (objective - direct).abs() < 1e-5 * (1.0 + direct.abs()),
        "{objective} vs {direct}"
    );
    assert!(gap.abs() > 1e-3, "a gap to differentiate");
    let base = ens.heads[k].params.clone();
    let mut errors = Vec::new();
    for i in 0..base.len() {
        let mut at = |d: f32| {
            ens.heads[k].params[i] = base[i] + d;
            ens.head_conservative_objective_gradient(k, &x, &y, &w, &x_off, beta, &mut Vec::new())
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        ens.heads[k].params[i] = base[i];
        errors.push((fd - grad[i]).abs() / (5e-3 + grad[i].abs()));
    }
    assert!(p95(errors) < 2e-2);
    // Beta 0 is the plain loss's gradient, bit for bit.
    let (mut plain, mut zero) = (Vec::new(), Vec::new());
    ens.head_loss_gradient(k, &x, &y, &w, &mut plain);
    ens.head_conservative_objective_gradient(k, &x, &y, &w, &x_off, 0.0, &mut zero);
    assert_eq!(plain, zero);
}
