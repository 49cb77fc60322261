//! Properties of the tabular engine checked against independent computations: central finite
//! differences of the validation value, the limits of alpha, Lemma 4.2, and dense vs sparse
//! evaluation.

use bopah::rl::envs::random_mdp::{generate, sample_trajectories, zeta_optimal_behaviour, RandomMdpSpec};
use bopah::rl::tabular::baselines::policy_iteration;
use bopah::rl::tabular::evaluation::{policy_reward, policy_system};
use bopah::rl::tabular::kl_policy_iteration::{
    kl_regularised_evaluation, kl_regularised_improvement, policy_entropy, regularised_reward, Start,
};
use bopah::rl::tabular::mdp::max_abs_diff;
use bopah::rl::tabular::{
    hypergradient, hypergradient_forward, kl_regularised_policy_iteration, rho, AlphaParameterisation, BehaviourPolicy,
    FiniteMdp,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Case {
    train: FiniteMdp,
    valid: FiniteMdp,
    mu: BehaviourPolicy,
    truth: FiniteMdp,
}

fn case(seed: u64, states: usize, episodes: usize) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spec = RandomMdpSpec {
        states,
        ..Default::default()
    };
    let env = generate(&spec, &mut rng);
    let mu = zeta_optimal_behaviour(&env.mdp, 0.5, &mut rng);
    let trajs = sample_trajectories(&env, &mu, episodes, 50, &mut rng);
    let problem = env.problem(&env.mdp.reward, &mu, &trajs);
    let (train, valid) = problem.fold_models(2).swap_remove(0);
    Case {
        train,
        valid,
        mu: BehaviourPolicy::new(mu),
        truth: env.mdp.clone(),
    }
}

const TIGHT: f64 = 1e-13;

fn valid_value(c: &Case, param: &AlphaParameterisation, psi: &[f64]) -> f64 {
    let alpha = param.alpha(psi);
    let sol = kl_regularised_policy_iteration(&c.train, &c.mu, &alpha, Start::Uniform, TIGHT);
    rho(&c.valid, &sol.policy)
}

fn check_against_finite_differences(c: &Case, param: &AlphaParameterisation, psi: &[f64]) {
    let alpha = param.alpha(psi);
    let sol = kl_regularised_policy_iteration(&c.train, &c.mu, &alpha, Start::Uniform, TIGHT);
    let hg = hypergradient(&c.train, &c.valid, &c.mu, param, &alpha, &sol);
    let forward = hypergradient_forward(&c.train, &c.valid, &c.mu, param, &alpha, &sol);
    let scale = hg.per_parameter.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-3);
    for d in 0..param.dof() {
        let h = 1e-5 * psi[d].max(1e-3);
        let mut up = psi.to_vec();
        let mut down = psi.to_vec();
        up[d] += h;
        down[d] -= h;
        let fd = (valid_value(c, param, &up) - valid_value(c, param, &down)) / (2.0 * h);
        let g = hg.per_parameter[d];
        let rel = (g - fd).abs() / scale;
        assert!(
            rel <= 1e-4,
            "{} d={d}: adjoint {g}, finite difference {fd}, relative error {rel}",
            param.name()
        );
        let rel_fwd = (g - forward[d]).abs() / scale;
        assert!(
            rel_fwd <= 1e-9,
            "{} d={d}: adjoint {g} vs forward {}",
            param.name(),
            forward[d]
        );
    }
}

#[test]
fn hypergradient_matches_finite_differences_for_a_global_alpha() {
    for seed in 0..4 {
        let c = case(seed, 12, 30);
        for a in [0.05, 0.3, 2.0] {
            check_against_finite_differences(&c, &AlphaParameterisation::global(12), &[a]);
        }
    }
}

#[test]
fn hypergradient_matches_finite_differences_per_state() {
    for seed in 0..3 {
        let c = case(100 + seed, 10, 40);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let psi: Vec<f64> = (0..10).map(|_| 10f64.powf(rng.gen_range(-1.5..0.5))).collect();
        check_against_finite_differences(&c, &AlphaParameterisation::per_state(10), &psi);
    }
}

#[test]
fn hypergradient_matches_finite_differences_for_featurised_alpha() {
    for seed in 0..3 {
        let states = 10;
        let c = case(200 + seed, states, 40);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Three positive features per state (alpha = xi . phi(s), eq. 13).
        let phi: Vec<f64> = (0..states * 3).map(|_| rng.gen_range(0.1..1.0)).collect();
        let param = AlphaParameterisation::Features { states, dof: 3, phi };
        check_against_finite_differences(&c, &param, &[0.2, 0.05, 0.4]);
    }
}

#[test]
fn a_large_alpha_gives_the_behaviour_policy() {
    let c = case(7, 15, 30);
    let sol = kl_regularised_policy_iteration(&c.train, &c.mu, &[1e7; 15], Start::Uniform, 1e-12);
    assert!(
        max_abs_diff(&sol.policy, c.mu.probs()) < 1e-5,
        "{}",
        max_abs_diff(&sol.policy, c.mu.probs())
    );
}

#[test]
fn zero_alpha_gives_the_mle_optimal_greedy_policy() {
    let c = case(8, 15, 30);
    let sol = kl_regularised_policy_iteration(&c.train, &c.mu, &[0.0; 15], Start::Uniform, 1e-12);
    let (_, v_opt, _) = policy_iteration(&c.train);
    // Same optimal value in the train MDP (the greedy policy may break ties differently).
    let v = rho(&c.train, &sol.policy);
    assert!((v - v_opt[0]).abs() < 1e-10, "{v} vs {}", v_opt[0]);
    // And the value of every state is optimal.
    let system = policy_system(&c.train, &sol.policy);
    let mut vs = policy_reward(c.train.actions, &sol.policy, &c.train.reward);
    system.solve(&mut vs);
    assert!(max_abs_diff(&vs, &v_opt) < 1e-10);
    // A tiny alpha approaches it continuously.
    let tiny = kl_regularised_policy_iteration(&c.train, &c.mu, &[1e-6; 15], Start::Uniform, 1e-12);
    assert!((rho(&c.train, &tiny.policy) - v_opt[0]).abs() < 1e-3);
}

#[test]
fn kl_regularised_policy_iteration_never_decreases_the_regularised_value() {
    for seed in 0..5 {
        let c = case(300 + seed, 12, 25);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let alpha: Vec<f64> = (0..12).map(|_| rng.gen_range(0.01..1.0)).collect();
        let reg = regularised_reward(&c.train, &c.mu, &alpha);
        // Start from a random policy.
        let mut pi: Vec<f64> = (0..12 * 4).map(|_| rng.gen_range(0.01..1.0)).collect();
        for row in pi.chunks_mut(4) {
            let z: f64 = row.iter().sum();
            row.iter_mut().for_each(|x| *x /= z);
        }
        let h = policy_entropy(4, &pi);
        let (mut v, mut q, _) = kl_regularised_evaluation(&c.train, &reg, &alpha, &pi, &h, None);
        let mut next = vec![0.0; pi.len()];
        let mut h_next = vec![0.0; 12];
        for _ in 0..20 {
            kl_regularised_improvement(4, &alpha, &q, &mut next, &mut h_next);
            let direct = policy_entropy(4, &next);
            assert!(
                max_abs_diff(&direct, &h_next) < 1e-12,
                "entropy from the log-partition function"
            );
            let (v2, q2, _) = kl_regularised_evaluation(&c.train, &reg, &alpha, &next, &h_next, None);
            for (k, (a, b)) in q2.iter().zip(&q).enumerate() {
                assert!(a >= &(b - 1e-10), "Q decreased at {k}: {b} -> {a}");
            }
            assert!(v2.iter().zip(&v).all(|(a, b)| *a >= b - 1e-10));
            pi.copy_from_slice(&next);
            v = v2;
            q = q2;
        }
    }
}

#[test]
fn the_true_value_is_finite_and_bounded_by_the_reward_scale() {
    let c = case(9, 20, 20);
    let sol = kl_regularised_policy_iteration(&c.train, &c.mu, &[0.1; 20], Start::Uniform, 1e-10);
    let v = rho(&c.truth, &sol.policy);
    assert!(v.is_finite() && (0.0..=1.0 / (1.0 - 0.95)).contains(&v));
}

#[test]
fn a_warm_start_on_the_same_model_reaches_the_same_fixed_point() {
    let c = case(11, 15, 30);
    let first = kl_regularised_policy_iteration(&c.train, &c.mu, &[0.05; 15], Start::Uniform, 1e-12);
    let alpha: Vec<f64> = (0..15).map(|s| 0.05 + 0.01 * (s % 3) as f64).collect();
    let warm = kl_regularised_policy_iteration(&c.train, &c.mu, &alpha, Start::SameModel(&first), 1e-12);
    let cold = kl_regularised_policy_iteration(&c.train, &c.mu, &alpha, Start::Uniform, 1e-12);
    assert!(max_abs_diff(&warm.policy, &cold.policy) < 1e-10);
    assert!(max_abs_diff(&warm.v_reg, &cold.v_reg) < 1e-9);
    assert!(warm.iterations < cold.iterations);
    // The reused factorisation belongs to the returned policy: re-solving with it reproduces V_reg.
    let reg = regularised_reward(&c.train, &c.mu, &alpha);
    let (v, _, _) = kl_regularised_evaluation(&c.train, &reg, &alpha, &warm.policy, &warm.entropy, None);
    assert!(max_abs_diff(&v, &warm.v_reg) < 1e-12);
}

/// Runs folds on rayon's pool, as the command line does.
struct ParallelFolds;

impl bopah::rl::tabular::bopah::FoldMap for ParallelFolds {
    fn map<T: Send, R: Send>(&self, items: &mut [T], f: &(dyn Fn(&mut T) -> R + Sync)) -> Vec<R> {
        use rayon::prelude::*;
        items.par_iter_mut().map(f).collect()
    }
}

#[test]
fn bopah_gives_identical_results_with_folds_run_in_parallel() {
    use bopah::rl::tabular::bopah::{bopah, bopah_with};
    use bopah::rl::tabular::{BopahConfig, Profile};
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let spec = RandomMdpSpec {
        states: 20,
        ..Default::default()
    };
    let env = generate(&spec, &mut rng);
    let mu = zeta_optimal_behaviour(&env.mdp, 0.9, &mut rng);
    let trajs = sample_trajectories(&env, &mu, 60, 50, &mut rng);
    let problem = env.problem(&env.mdp.reward, &mu, &trajs);
    for profile in [Profile::Reference, Profile::Paper] {
        let mut config = BopahConfig::new(profile);
        config.folds = 3;
        config.max_iterations = 200;
        let param = AlphaParameterisation::per_state(20);
        let cont = &mut |_: bopah::rl::tabular::bopah::Progress| std::ops::ControlFlow::Continue(());
        let a = bopah(&problem, &param, &config, cont).unwrap();
        let b = bopah_with(&problem, &param, &config, cont, &ParallelFolds).unwrap();
        assert_eq!(a.psi, b.psi);
        assert_eq!(a.policy, b.policy);
        assert_eq!(a.validation_curve, b.validation_curve);
    }
}
