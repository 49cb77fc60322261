//! Bootstrapped critic ensembles: resample counts, the lower confidence bound, and the weighted
//! head loss against a plain regression step and finite differences.

use bopah::rl::adam::Adam;
use bopah::rl::continuous::ensemble::{bootstrap_weights, lower_confidence_bound, Ensemble};
use bopah::rl::continuous::mlp::{squared_error_gradient, MlpTape};
use bopah::rl::continuous::standard_normal;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn bootstrap_counts_sum_to_the_batch_per_head_and_the_lcb_is_mean_minus_std() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let w = bootstrap_weights(64, 5, &mut rng);
    for k in 0..5 {
        let total: f32 = (0..64).map(|b| w[b * 5 + k]).sum();
        assert_eq!(total, 64.0);
    }
    assert!(
        w.contains(&0.0) && w.iter().any(|c| *c >= 2.0),
        "a resample, not all ones"
    );
    // Values 1, 2, 3, 4, 5: mean 3, population std sqrt(2).
    let lcb = lower_confidence_bound(&[1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 7.0, 7.0, 7.0, 7.0], 5, 1.0);
    assert!((lcb[0] - (3.0 - 2f32.sqrt())).abs() < 1e-6);
    assert_eq!(lcb[1], 7.0);
}

#[test]
fn unit_weights_give_each_head_a_plain_regression_step_and_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (batch, heads) = (8, 3);
    let mut ens = Ensemble::new(heads, &[4, 6, 1], 1e-2, &mut rng);
    let x: Vec<f32> = (0..batch * 4).map(|_| standard_normal(&mut rng)).collect();
    let y: Vec<f32> = (0..batch).map(|_| standard_normal(&mut rng)).collect();
    // Independent copies trained with the plain squared-error step.
    let mut plain: Vec<_> = ens.heads.clone();
    let mut opts: Vec<Adam<f32>> = plain.iter().map(|h| Adam::new(h.params.len(), 1e-2)).collect();
    let ones = vec![1.0f32; batch * heads];
    ens.regression_step(&x, &y, &ones);
    for (h, o) in plain.iter_mut().zip(&mut opts) {
        let (mut t, mut d, mut g) = (MlpTape::default(), Vec::new(), vec![0.0; h.params.len()]);
        squared_error_gradient(h, &x, &y, batch, &mut t, &mut d, &mut g);
        o.descend(&mut h.params, &g);
    }
    for (a, b) in ens.heads.iter().zip(&plain) {
        for (p, q) in a.params.iter().zip(&b.params) {
            assert!((p - q).abs() < 1e-6);
        }
    }
    // Bootstrap weights: the weighted loss's gradient against central differences.
    let w = bootstrap_weights(batch, heads, &mut rng);
    let k = 1;
    let mut grad = Vec::new();
    ens.head_loss_gradient(k, &x, &y, &w, &mut grad);
    let base = ens.heads[k].params.clone();
    let mut worst: f32 = 0.0;
    for i in 0..base.len() {
        let mut at = |d: f32| {
            ens.heads[k].params[i] = base[i] + d;
            ens.head_loss_gradient(k, &x, &y, &w, &mut Vec::new())
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        ens.heads[k].params[i] = base[i];
        worst = worst.max((fd - grad[i]).abs() / (5e-3 + grad[i].abs()));
    }
    assert!(worst < 2e-2, "worst relative error {worst}");
}

#[test]
fn the_klac_actor_loss_gradient_matches_finite_differences() {
    use bopah::rl::continuous::behaviour_model::BehaviourModel;
    use bopah::rl::continuous::klac::klac_actor_loss_gradient;
    use bopah::rl::continuous::mlp::Mlp;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (od, ad, b) = (3, 2, 5);
    let mut actor = Mlp::new(&[od, 8, 2 * ad], &mut rng);
    let behaviour = BehaviourModel::new(od, ad, 8, 1e-3, &mut rng);
    let reward = Ensemble::new(3, &[od + ad, 8, 1], 1e-3, &mut rng);
    let kl = Ensemble::new(3, &[od + ad, 8, 1], 1e-3, &mut rng);
    let obs: Vec<f32> = (0..b * od).map(|_| standard_normal(&mut rng)).collect();
    let eps: Vec<f32> = (0..b * ad).map(|_| standard_normal(&mut rng)).collect();
    let alpha = 0.7;
    let mut grad = Vec::new();
    klac_actor_loss_gradient(&actor, &behaviour, &reward, &kl, alpha, &obs, &eps, &mut grad);
    let base = actor.params.clone();
    let mut errors = Vec::new();
    for i in 0..base.len() {
        let mut at = |d: f32| {
            actor.params[i] = base[i] + d;
            klac_actor_loss_gradient(&actor, &behaviour, &reward, &kl, alpha, &obs, &eps, &mut Vec::new())
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        actor.params[i] = base[i];
        errors.push((fd - grad[i]).abs() / (1e-2 + grad[i].abs()));
    }
    errors.sort_by(f32::total_cmp);
    let p95 = errors[errors.len() * 95 / 100];
    assert!(
        p95 < 2e-2,
        "95th percentile relative error {p95}; worst {}",
        errors.last().unwrap()
    );
    assert!(grad.iter().any(|g| g.abs() > 1e-3), "a gradient that is not all zero");
}

#[test]
fn dataset_bootstrap_weights_are_drawn_once_per_sample_and_travel_with_the_minibatch() {
    use bopah::rl::continuous::transitions::Transitions;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (n, heads) = (500, 5);
    let mut data = Transitions::new(1, 1);
    for i in 0..n {
        // The reward names the row.
        data.push(&[0.1], &[0.0], i as f32, &[0.2], false);
    }
    let data = data.with_bootstrap(heads, &mut rng);
    for k in 0..heads {
        let total: f32 = (0..n).map(|i| data.bootstrap[i * heads + k]).sum();
        assert_eq!(total, n as f32, "head {k}: a multinomial(N, 1/N) count per sample");
        let unused = (0..n).filter(|&i| data.bootstrap[i * heads + k] == 0.0).count() as f64 / n as f64;
        assert!(
            (unused - (-1.0f64).exp()).abs() < 0.06,
            "about 1/e of the rows unused: {unused}"
        );
    }
    let mut batch = Transitions::default();
    for _ in 0..3 {
        data.sample_into(64, &mut rng, &mut batch);
        let w = batch.bootstrap_weights(heads, &mut rng);
        for (b, r) in batch.rewards.iter().enumerate() {
            let i = *r as usize;
            assert_eq!(
                &w[b * heads..(b + 1) * heads],
                &data.bootstrap[i * heads..(i + 1) * heads]
            );
        }
    }
    // Without dataset weights a minibatch is resampled afresh: counts sum to the batch size.
    let plain = Transitions {
        bootstrap: Vec::new(),
        bootstrap_heads: 0,
        ..batch.clone()
    };
    let w = plain.bootstrap_weights(heads, &mut rng);
    for k in 0..heads {
        assert_eq!((0..64).map(|b| w[b * heads + k]).sum::<f32>(), 64.0);
    }
}
