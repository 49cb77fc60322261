//! The tanh-Gaussian head and SAC: analytic KL against Monte Carlo, reparameterisation
//! derivatives and the actor loss's gradient against finite differences, and SAC learning to
//! swing Pendulum up.

use bopah::rl::continuous::sac::{pendulum_observation, train_on_pendulum, Sac, SacConfig};
use bopah::rl::continuous::tanh_gaussian::{gaussian_kl, log_prob_of, sample};
use bopah::rl::envs::pendulum::{Pendulum, PendulumVersion, MAX_TORQUE};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let z: f64 = StandardNormal.sample(rng);
    z as f32
}

#[test]
fn the_analytic_kl_of_two_tanh_gaussians_matches_monte_carlo() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for (m1, ls1, m2, ls2) in [
        (0.3f32, -0.5f32, -0.2f32, -0.1f32),
        (1.2, -1.0, 0.9, -0.7),
        (0.0, 0.2, 0.4, 0.0),
    ] {
        let n = 400_000;
        let mut sum = 0.0f64;
        let mut sq = 0.0f64;
        for _ in 0..n {
            let a = sample(m1, ls1, normal(&mut rng)).action;
            // Keep away from the clip at 1 - 1e-6, where f32 atanh loses the tail.
            if a.abs() > 0.9999 {
                continue;
            }
            let d = f64::from(log_prob_of(m1, ls1, a) - log_prob_of(m2, ls2, a));
            sum += d;
            sq += d * d;
        }
        let mean = sum / n as f64;
        let se = ((sq / n as f64 - mean * mean) / n as f64).sqrt();
        let kl = gaussian_kl(f64::from(m1), f64::from(ls1), f64::from(m2), f64::from(ls2));
        assert!((mean - kl).abs() < 4.0 * se + 1e-3, "MC {mean} ± {se} vs analytic {kl}");
    }
}

#[test]
fn reparameterised_derivatives_match_finite_differences() {
    for (m, ls, eps) in [(0.3f32, -0.4f32, 0.7f32), (-1.1, 0.1, -1.3), (0.05, -2.0, 0.2)] {
        let s = sample(m, ls, eps);
        let h = 1e-3f32;
        let fd = |f: &dyn Fn(f32, f32) -> f32, dm: f32, dl: f32| (f(m + dm, ls + dl) - f(m - dm, ls - dl)) / (2.0 * h);
        let logp = |m: f32, l: f32| sample(m, l, eps).log_prob;
        let act = |m: f32, l: f32| sample(m, l, eps).action;
        for (got, want) in [
            (s.dlogp_dmean, fd(&logp, h, 0.0)),
            (s.dlogp_dlogstd, fd(&logp, 0.0, h)),
            (s.da_dmean, fd(&act, h, 0.0)),
            (s.da_dlogstd, fd(&act, 0.0, h)),
        ] {
            assert!(
                (got - want).abs() < 2e-3 * (1.0 + want.abs()),
                "{got} vs finite difference {want}"
            );
        }
        assert!((s.log_prob - log_prob_of(m, ls, s.action)).abs() < 1e-3);
    }
}

#[test]
fn the_actor_loss_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let config = SacConfig {
        hidden: 8,
        ..SacConfig::default()
    };
    let mut agent = Sac::new(3, 2, config, &mut rng);
    agent.log_alpha = -0.7;
    let b = 6;
    let obs: Vec<f32> = (0..b * 3).map(|_| normal(&mut rng)).collect();
    let eps: Vec<f32> = (0..b * 2).map(|_| normal(&mut rng)).collect();
    let mut grad = Vec::new();
    agent.actor_loss_gradient(&obs, &eps, &mut grad);
    let base = agent.actor.params.clone();
    let mut errors = Vec::new();
    for i in 0..base.len() {
        let mut at = |d: f32| {
            agent.actor.params[i] = base[i] + d;
            agent.actor_loss_gradient(&obs, &eps, &mut Vec::new()).0
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        agent.actor.params[i] = base[i];
        errors.push((fd - grad[i]).abs() / (1e-2 + grad[i].abs()));
    }
    errors.sort_by(f32::total_cmp);
    // A ReLU kink or a switch of the smaller critic inside the step can spoil a coordinate.
    let p95 = errors[errors.len() * 95 / 100];
    assert!(
        p95 < 2e-2,
        "95th percentile relative error {p95}; worst {}",
        errors.last().unwrap()
    );
}

#[test]
fn sac_learns_to_swing_pendulum_up_in_ten_thousand_steps() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let agent = train_on_pendulum(
        PendulumVersion::V1,
        10_000,
        SacConfig::default(),
        &mut rng,
        &mut |_, _| {},
    );
    let evaluate = |policy: &dyn Fn(&[f32], &mut ChaCha8Rng) -> f32, rng: &mut ChaCha8Rng| {
        let mut total = 0.0;
        for _ in 0..10 {
            let mut env = Pendulum::reset(PendulumVersion::V1, rng);
            loop {
                let a = policy(&pendulum_observation(&env), rng);
                let step = env.step(f64::from(a) * MAX_TORQUE);
                total += step.reward;
                if step.timeout {
                    break;
                }
            }
        }
        total / 10.0
    };
    let trained = evaluate(&|o, r| agent.act(o, false, r)[0], &mut rng);
    let random = evaluate(&|_, r| rand::Rng::gen_range(r, -1.0f32..1.0), &mut rng);
    assert!(
        trained > -400.0 && random < -900.0,
        "trained {trained}, random {random}"
    );
}

#[test]
fn the_behaviour_model_likelihood_gradient_matches_finite_differences_and_fits() {
    use bopah::rl::continuous::behaviour_model::BehaviourModel;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut model = BehaviourModel::new(2, 1, 8, 3e-3, &mut rng);
    let b = 5;
    let obs: Vec<f32> = (0..b * 2).map(|_| normal(&mut rng)).collect();
    let acts: Vec<f32> = (0..b).map(|_| (0.8 * normal(&mut rng)).tanh()).collect();
    let mut grad = Vec::new();
    model.nll_gradient(&obs, &acts, &mut grad);
    let base = model.net.params.clone();
    let mut worst: f32 = 0.0;
    for i in 0..base.len() {
        let mut at = |d: f32| {
            model.net.params[i] = base[i] + d;
            model.nll_gradient(&obs, &acts, &mut Vec::new())
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        model.net.params[i] = base[i];
        worst = worst.max((fd - grad[i]).abs() / (1e-2 + grad[i].abs()));
    }
    assert!(worst < 2e-2, "worst relative error {worst}");

    // Data from mu(a|s) = tanh(N(0.5 s_0 - 0.3, 0.2^2)): the fit recovers mean and spread.
    let mut model = BehaviourModel::new(2, 1, 32, 3e-3, &mut rng);
    let n = 4096;
    let obs: Vec<f32> = (0..n * 2).map(|_| normal(&mut rng)).collect();
    let acts: Vec<f32> = (0..n)
        .map(|i| (0.5 * obs[2 * i] - 0.3 + 0.2 * normal(&mut rng)).tanh())
        .collect();
    for step in 0..3000 {
        let lo = (step * 64) % (n - 64);
        model.train_step(&obs[lo * 2..(lo + 64) * 2], &acts[lo..lo + 64], &mut grad);
    }
    let mut tape = bopah::rl::continuous::mlp::MlpTape::default();
    let out = model.net.forward(&[1.0, 0.0], 1, &mut tape);
    assert!((out[0] - 0.2).abs() < 0.1, "mean {}", out[0]);
    assert!((out[1].exp() - 0.2).abs() < 0.08, "std {}", out[1].exp());
}
