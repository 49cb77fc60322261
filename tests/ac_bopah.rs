//! The AC-BOPAH trainer: the hypergradient schedule (warm-up, then every H_f steps), the
//! reference profile's clips, the paper's network sizes, and determinism by seed.

use bopah::rl::continuous::ac_bopah::{
    AcBopah, AcBopahConfig, AlphaFeatures, HypergradientConfig, Transitions, ValidationTrajectory,
};
use bopah::rl::continuous::alpha::AlphaParameters;
use bopah::rl::continuous::features::RbfFeatures;
use bopah::rl::continuous::standard_normal;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Short random-walk episodes in 2-D with a reward for staying near the origin.
fn episodes(n: usize, len: usize, rng: &mut ChaCha8Rng) -> (Transitions, Vec<ValidationTrajectory>) {
    let mut d = Transitions::new(2, 1);
    let mut trajectories = Vec::new();
    for _ in 0..n {
        let mut s = [standard_normal(rng), standard_normal(rng)];
        let mut t = ValidationTrajectory::default();
        for step in 0..len {
            let a = (0.5 * standard_normal(rng)).tanh();
            let next = [0.9 * s[0] + 0.3 * a, 0.9 * s[1] - 0.1 * a];
            let r = -(s[0] * s[0] + s[1] * s[1]) - 0.1 * a * a;
            d.push(&s, &[a], r, &next, step + 1 == len);
            t.observations.extend(s);
            t.actions.push(a);
            t.rewards.push(r);
            s = next;
        }
        trajectories.push(t);
    }
    (d, trajectories)
}

fn config() -> AcBopahConfig {
    AcBopahConfig {
        hidden: 12,
        heads: 3,
        batch: 16,
        hypergradient: HypergradientConfig {
            interval: 5,
            warmup: 10,
            actions: 4,
            trajectories: Some(3),
            learning_rate: 0.1,
            log_clip: 7.0,
            ..HypergradientConfig::default()
        },
        ..AcBopahConfig::default()
    }
}

fn rbf(train: &Transitions, k: usize) -> AlphaFeatures {
    let points: Vec<f64> = train.observations.iter().map(|&x| f64::from(x)).collect();
    AlphaFeatures::Rbf(RbfFeatures::fit(&points, 2, k))
}

#[test]
fn xi_moves_only_at_hypergradient_steps_and_the_reference_profile_stays_in_its_clips() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (train, _) = episodes(20, 10, &mut rng);
    let (valid, trajectories) = episodes(6, 10, &mut rng);
    let features = rbf(&train, 4);
    let d = features.len();
    assert_eq!(d, 5, "four centres plus the remainder");
    let alpha = AlphaParameters::Reference {
        log_dep: vec![0.0; d],
        log_ind: 0.0,
    };
    let mut agent = AcBopah::new(2, 1, features, alpha, config(), &mut rng);
    // The KL critic has one output per feature and hidden int(12 sqrt 5) = 26.
    assert_eq!(agent.kl.q.outputs, d);
    assert_eq!(agent.kl.q.heads[0].sizes, vec![3, 26, 26, d]);
    let mut updates = Vec::new();
    let mut xi = agent.alpha.xi();
    for _ in 0..30 {
        let (_, hyper) = agent.step(&train, &valid, &trajectories, &mut rng);
        let now = agent.alpha.xi();
        match hyper {
            Some(h) => {
                updates.push(h.step);
                assert_eq!(h.xi, now);
                assert!(h.gradient.iter().all(|g| g.is_finite()));
                assert!(now.iter().all(|x| (0.75 - 1e-9..=500.0 + 1e-9).contains(x)), "{now:?}");
            }
            None => assert_eq!(now, xi, "xi changed outside a hypergradient step"),
        }
        xi = now;
    }
    assert_eq!(updates, vec![10, 15, 20, 25, 30]);
    // The first update clipped the independent part from 0 up to log 1.5.
    if let AlphaParameters::Reference { log_ind, .. } = agent.alpha {
        assert!(log_ind >= 1.5f64.ln() - 1e-12);
    }
}

#[test]
fn an_ascent_step_follows_the_sign_of_the_hypergradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let (train, _) = episodes(20, 10, &mut rng);
    let (valid, trajectories) = episodes(6, 10, &mut rng);
    let alpha = AlphaParameters::Log {
        log_xi: vec![100f64.ln()],
        bounds: None,
    };
    let mut agent = AcBopah::new(2, 1, AlphaFeatures::Constant, alpha, config(), &mut rng);
    for _ in 0..30 {
        if let (_, Some(h)) = agent.step(&train, &valid, &trajectories, &mut rng) {
            // Adam's first step moves each log-parameter by the learning rate along the sign.
            if h.step == 10 {
                let expected = 100.0 * (0.1 * h.gradient[0].signum()).exp();
                assert!((h.xi[0] - expected).abs() < 1e-6 * expected, "{:?} vs {expected}", h.xi);
            }
        }
    }
    assert_ne!(agent.alpha.xi()[0], 100.0);
}

#[test]
fn the_same_seed_gives_the_same_alpha_and_actor() {
    let run = || {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let (train, _) = episodes(20, 10, &mut rng);
        let (valid, trajectories) = episodes(6, 10, &mut rng);
        let features = rbf(&train, 3);
        let alpha = AlphaParameters::Log {
            log_xi: vec![100f64.ln(); features.len()],
            bounds: None,
        };
        let mut agent = AcBopah::new(2, 1, features, alpha, config(), &mut rng);
        for _ in 0..25 {
            agent.step(&train, &valid, &trajectories, &mut rng);
        }
        (
            agent.alpha.xi(),
            agent.actor.params.clone(),
            agent.validation_returns(&trajectories),
        )
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    assert!(a.0.iter().all(|x| *x != 100.0), "xi was trained");
}

/// A reference-profile agent with three RBF centres after 40 steps (alpha not yet moved), and
/// its validation trajectories, for the estimator tests.
fn trained_agent(seed: u64) -> (AcBopah, Vec<ValidationTrajectory>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (train, _) = episodes(20, 10, &mut rng);
    let (valid, trajectories) = episodes(4, 12, &mut rng);
    let features = rbf(&train, 3);
    let d = features.len();
    let alpha = AlphaParameters::Reference {
        log_dep: vec![0.0; d],
        log_ind: 0.5,
    };
    let mut cfg = config();
    cfg.hypergradient.trajectories = None;
    cfg.hypergradient.warmup = 1_000;
    let mut agent = AcBopah::new(2, 1, features, alpha, cfg, &mut rng);
    for _ in 0..40 {
        agent.step(&train, &valid, &trajectories, &mut rng);
    }
    (agent, trajectories)
}

/// The trainer's estimator against eq. 18 written out: chi at every state from
/// `state_hypergradient`, summed by `trajectory_hypergradient` with the same importance weights;
/// and the state-subsampled estimator is unbiased for it: its mean over many draws agrees with
/// the full one's within their standard errors, and drawing every state gives the full one.
#[test]
fn the_hypergradient_is_eq_18_and_its_state_subsample_is_unbiased() {
    use bopah::rl::continuous::hypergradient::trajectory_hypergradient;
    let (agent, trajectories) = trained_agent(13);
    let d = agent.features.len();
    // With two actions per state the covariances are noisy; many repeats average it out.
    let draws = 400;
    let estimate = |agent: &AcBopah, seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let runs: Vec<Vec<f64>> = (0..draws)
            .map(|_| agent.hypergradient(&trajectories, &mut rng))
            .collect();
        let mean: Vec<f64> = (0..d)
            .map(|k| runs.iter().map(|r| r[k]).sum::<f64>() / draws as f64)
            .collect();
        let se: Vec<f64> = (0..d)
            .map(|k| {
                let var = runs.iter().map(|r| (r[k] - mean[k]).powi(2)).sum::<f64>() / (draws - 1) as f64;
                (var / draws as f64).sqrt()
            })
            .collect();
        (mean, se)
    };
    let (full, full_se) = estimate(&agent, 1);
    let mut sub_agent = agent.clone();
    sub_agent.config.hypergradient.states = Some(3);
    let (sub, sub_se) = estimate(&sub_agent, 2);
    for k in 0..d {
        let se = (full_se[k].powi(2) + sub_se[k].powi(2)).sqrt();
        assert!(
            (full[k] - sub[k]).abs() < 4.0 * se + 1e-12,
            "xi_{k}: {} vs {} (s.e. {se})",
            full[k],
            sub[k]
        );
        assert!(sub_se[k] >= full_se[k] * 0.9, "subsampling adds variance");
    }
    // Every state drawn: the same draws of actions as the full estimator, bit for bit.
    let mut all_states = agent.clone();
    all_states.config.hypergradient.states = Some(12);
    let (a, b) = (
        agent.hypergradient(&trajectories, &mut ChaCha8Rng::seed_from_u64(5)),
        all_states.hypergradient(&trajectories, &mut ChaCha8Rng::seed_from_u64(5)),
    );
    assert_eq!(a, b);
    // Eq. 18 written out from its parts, with the same action draws.
    let mut draw = ChaCha8Rng::seed_from_u64(7);
    let trainer = agent.hypergradient(&trajectories, &mut draw);
    let mut draw = ChaCha8Rng::seed_from_u64(7);
    let (chi, ratios) = agent.hypergradient_parts(&trajectories, &mut draw);
    let h = &agent.config.hypergradient;
    let by_parts = trajectory_hypergradient(&chi, &ratios, f64::from(agent.config.gamma), h.log_clip, h.weights);
    for (x, y) in trainer.iter().zip(&by_parts) {
        assert!((x - y).abs() <= 1e-12 * (1.0 + y.abs()), "{trainer:?} vs {by_parts:?}");
    }
}

/// The end-of-run probe of the validation signal: at the trainer's own LCB width its
/// hypergradient is the trainer's, draw for draw; the valid critic's value falls linearly in
/// the width (`mean - kappa sd` at the same draws); its weighted IS estimate is the off-policy
/// module's, given the same log ratios.
#[test]
fn the_validation_probe_reads_the_trainers_hypergradient_and_a_linear_lcb() {
    use bopah::rl::off_policy::weighted_per_decision_estimate;
    let (agent, trajectories) = trained_agent(17);
    let probe = agent.validation_probe(&trajectories, &mut ChaCha8Rng::seed_from_u64(3));
    let own = agent.hypergradient(&trajectories, &mut ChaCha8Rng::seed_from_u64(3));
    assert_eq!(probe.at(agent.config.lcb_kappa).unwrap().hypergradient, own);
    assert_eq!(probe.trainer_hypergradient(), Some(own.as_slice()));
    let value = |k: f32| probe.at(k).unwrap().value;
    let (v0, v2, v4) = (value(0.0), value(2.0), value(4.0));
    assert!(v0 > v2 && v2 > v4, "{v0} {v2} {v4}");
    assert!(
        ((v0 - v4) - 2.0 * (v0 - v2)).abs() < 1e-4 * (v0 - v4).abs(),
        "{v0} {v2} {v4}"
    );
    // The widths change the hypergradient only through the valid critic.
    assert_ne!(
        probe.at(0.0).unwrap().hypergradient,
        probe.at(4.0).unwrap().hypergradient
    );
    let rewards: Vec<Vec<f64>> = trajectories
        .iter()
        .map(|t| t.rewards.iter().map(|&r| f64::from(r)).collect())
        .collect();
    let ratios: Vec<Vec<f64>> = trajectories.iter().map(|t| agent.log_ratios(t)).collect();
    let (wpdis, ess) = weighted_per_decision_estimate(&rewards, &ratios, f64::from(agent.config.gamma));
    assert_eq!((probe.weighted_is, probe.effective_trajectories), (wpdis, ess));
    assert!((1.0..=4.0).contains(&ess), "{ess}");
    assert_eq!(probe.trajectories, 4);
}

/// A hypergradient taken in pieces of `HYPERGRADIENT_CHUNK` trajectories: `between` is asked
/// after every piece but the last, the result is eq. 18 written out and the same bit for bit
/// on three threads, and a stop at the first chance ends it there.
#[test]
fn a_hypergradient_in_pieces_is_eq_18_on_any_threads_and_stops_between_pieces() {
    use bopah::jobs::threads::JobThreads;
    use bopah::rl::continuous::ac_bopah::{HypergradientProgress, HYPERGRADIENT_CHUNK};
    use bopah::rl::continuous::hypergradient::trajectory_hypergradient;
    use bopah::rl::fold_map::Sequential;
    use std::ops::ControlFlow;
    let (agent, _) = trained_agent(17);
    let total = 2 * HYPERGRADIENT_CHUNK + 5;
    let (_, trajectories) = episodes(total, 12, &mut ChaCha8Rng::seed_from_u64(3));
    let draws = || ChaCha8Rng::seed_from_u64(9);
    let mut asked = Vec::new();
    let whole = agent.hypergradient_interruptible(&Sequential, &trajectories, &mut draws(), &mut |p| {
        asked.push(p);
        ControlFlow::Continue(())
    });
    let ControlFlow::Continue(whole) = whole else {
        panic!("never asked to stop")
    };
    let progress = |done| HypergradientProgress { done, total };
    assert_eq!(
        asked,
        vec![progress(HYPERGRADIENT_CHUNK), progress(2 * HYPERGRADIENT_CHUNK)]
    );
    let (chi, ratios) = agent.hypergradient_parts(&trajectories, &mut draws());
    let h = &agent.config.hypergradient;
    let by_parts = trajectory_hypergradient(&chi, &ratios, f64::from(agent.config.gamma), h.log_clip, h.weights);
    for (x, y) in whole.iter().zip(&by_parts) {
        assert!((x - y).abs() <= 1e-12 * (1.0 + y.abs()), "{whole:?} vs {by_parts:?}");
    }
    assert_eq!(
        whole,
        agent.hypergradient_with(&JobThreads::new(3), &trajectories, &mut draws())
    );
    let mut calls = 0;
    let stopped = agent.hypergradient_interruptible(&Sequential, &trajectories, &mut draws(), &mut |_| {
        calls += 1;
        ControlFlow::Break(())
    });
    assert_eq!((stopped, calls), (ControlFlow::Break(()), 1));
}

/// The schedule's count of hypergradient steps (what the time left is estimated from) is the
/// trainer's, and agrees with counting the due steps one by one.
#[test]
fn the_hypergradients_due_by_a_step_are_the_ones_the_trainer_takes() {
    for warmup in [0, 1, 7, 10] {
        for interval in [1, 3, 5] {
            let h = HypergradientConfig {
                warmup,
                interval,
                ..HypergradientConfig::default()
            };
            let mut count = 0;
            for step in 1..=40u64 {
                count += u64::from(step >= warmup && (step - warmup) % interval == 0);
                assert_eq!(
                    h.due_by(step),
                    count,
                    "warm-up {warmup}, interval {interval}, step {step}"
                );
            }
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (train, _) = episodes(10, 10, &mut rng);
    let (valid, trajectories) = episodes(4, 12, &mut rng);
    let features = rbf(&train, 3);
    let alpha = AlphaParameters::Reference {
        log_dep: vec![0.0; features.len()],
        log_ind: 0.0,
    };
    let mut agent = AcBopah::new(2, 1, features, alpha, config(), &mut rng);
    let taken = (0..40)
        .filter(|_| agent.step(&train, &valid, &trajectories, &mut rng).1.is_some())
        .count() as u64;
    assert_eq!(taken, agent.config.hypergradient.due_by(40));
}

/// `hypergradient_flops` against the matrix products the hypergradient does, as the thread's
/// counter counts them: every trajectory and state, a draw of states, a draw of trajectories.
#[test]
fn the_hypergradients_arithmetic_is_what_its_products_count() {
    use bopah::rl::continuous::matmul::flops;
    let (agent, trajectories) = trained_agent(23);
    for (states, picked) in [(None, None), (Some(3), None), (None, Some(2)), (Some(5), Some(3))] {
        let mut a = agent.clone();
        a.config.hypergradient.states = states;
        a.config.hypergradient.trajectories = picked;
        let before = flops();
        a.hypergradient(&trajectories, &mut ChaCha8Rng::seed_from_u64(1));
        let counted = flops() - before;
        assert_eq!(a.hypergradient_flops(&trajectories), counted, "{states:?} {picked:?}");
        assert!(counted > 0);
    }
}
