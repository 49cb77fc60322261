//! The BCQ and BEAR-QL baselines: their losses against finite differences (the perturbation
//! network's, BEAR's actor loss with and without the Q term, the Laplacian MMD), the soft
//! clipped double-Q target against its definition, BEAR's Lagrange multiplier moving the way
//! the constraint says, and determinism by seed. Finite differences in f32 arithmetic are
//! compared on the bulk of parameters (95th percentile), as the other loss tests do.

use bopah::rl::continuous::bcq::{perturbation_loss_gradient, perturbed_actions, Bcq, BcqConfig};
use bopah::rl::continuous::bear::{bear_actor_loss_gradient, laplacian_mmd, Bear, BearConfig};
use bopah::rl::continuous::mlp::{Mlp, MlpTape};
use bopah::rl::continuous::q_critics::{
    argmax_over_candidates, max_over_candidates, ConstrainedBaselineConfig, QCritics,
};
use bopah::rl::continuous::standard_normal;
use bopah::rl::continuous::transitions::Transitions;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn p95(mut errors: Vec<f32>) -> f32 {
    errors.sort_by(f32::total_cmp);
    errors[errors.len() * 95 / 100]
}

fn gaussian(n: usize, scale: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| scale * standard_normal(rng)).collect()
}

/// Relative errors of `grad` against central differences of `loss` over `params`.
fn finite_difference_errors(params: &mut [f32], grad: &[f32], h: f32, loss: impl Fn(&[f32]) -> f32) -> Vec<f32> {
    let base = params.to_vec();
    (0..base.len())
        .map(|i| {
            params[i] = base[i] + h;
            let up = loss(params);
            params[i] = base[i] - h;
            let down = loss(params);
            params[i] = base[i];
            let fd = (up - down) / (2.0 * h);
            (fd - grad[i]).abs() / (5e-3 + grad[i].abs())
        })
        .collect()
}

#[test]
fn the_laplacian_mmd_and_its_gradient_match_a_direct_computation_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (dim, sigma) = (2, 0.7);
    let x = gaussian(4 * dim, 1.0, &mut rng);
    let mut y = gaussian(5 * dim, 1.0, &mut rng);
    let (mmd, grad) = laplacian_mmd(&x, &y, dim, sigma);
    // Direct: the three kernel means written out in f64.
    let k = |a: &[f32], b: &[f32]| {
        (-a.iter().zip(b).map(|(p, q)| f64::from((p - q).abs())).sum::<f64>() / (2.0 * f64::from(sigma))).exp()
    };
    let mean = |a: &[f32], b: &[f32]| {
        let (na, nb) = (a.len() / dim, b.len() / dim);
        let mut t = 0.0;
        for i in 0..na {
            for j in 0..nb {
                t += k(&a[i * dim..(i + 1) * dim], &b[j * dim..(j + 1) * dim]);
            }
        }
        t / (na * nb) as f64
    };
    let direct = (mean(&x, &x) + mean(&y, &y) - 2.0 * mean(&x, &y) + 1e-6).sqrt();
    assert!((f64::from(mmd) - direct).abs() < 1e-5, "{mmd} vs {direct}");
    let errors = finite_difference_errors(&mut y, &grad, 1e-3, |y| laplacian_mmd(&x, y, dim, sigma).0);
    assert!(p95(errors) < 1e-2);
    // Identical sets have (almost) no discrepancy; moving y away raises it.
    assert!(laplacian_mmd(&x, &x, dim, sigma).0 < 2e-3);
    let far: Vec<f32> = x.iter().map(|v| v + 3.0).collect();
    assert!(laplacian_mmd(&x, &far, dim, sigma).0 > mmd.min(0.5));
}

#[test]
fn the_perturbation_loss_and_its_gradient_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (od, ad, rows, phi) = (3, 2, 6, 0.4);
    let mut net = Mlp::new(&[od + ad, 8, 8, ad], &mut rng);
    let critic = Mlp::new(&[od + ad, 8, 8, 1], &mut rng);
    let obs = gaussian(rows * od, 1.0, &mut rng);
    // Generated actions well inside (-1, 1), so no perturbed action sits on the clip.
    let generated: Vec<f32> = gaussian(rows * ad, 0.2, &mut rng)
        .iter()
        .map(|a| a.clamp(-0.5, 0.5))
        .collect();
    let mut grad = Vec::new();
    let loss = perturbation_loss_gradient(&net, &critic, &obs, &generated, phi, &mut grad);
    // The loss against -mean Q_1 at the perturbed actions computed separately.
    let mut sa = Vec::new();
    for b in 0..rows {
        sa.extend_from_slice(&obs[b * od..(b + 1) * od]);
        sa.extend_from_slice(&generated[b * ad..(b + 1) * ad]);
    }
    let (moved, raw) = perturbed_actions(&net, &sa, rows, ad, phi);
    for (i, m) in moved.iter().enumerate() {
        assert!((m - generated[i] - phi * raw[i].tanh()).abs() < 1e-6);
        assert!(
            (m - generated[i]).abs() <= phi + 1e-6,
            "the perturbation is bounded by Phi"
        );
    }
    let mut q_in = Vec::new();
    for b in 0..rows {
        q_in.extend_from_slice(&obs[b * od..(b + 1) * od]);
        q_in.extend_from_slice(&moved[b * ad..(b + 1) * ad]);
    }
    let q = critic.forward(&q_in, rows, &mut MlpTape::default()).to_vec();
    let direct = -q.iter().sum::<f32>() / rows as f32;
    assert!((loss - direct).abs() < 1e-5, "{loss} vs {direct}");
    let sizes = net.sizes.clone();
    let errors = finite_difference_errors(&mut net.params, &grad, 1e-3, |p| {
        let n = Mlp {
            sizes: sizes.clone(),
            params: p.to_vec(),
        };
        perturbation_loss_gradient(&n, &critic, &obs, &generated, phi, &mut Vec::new())
    });
    let e = p95(errors);
    assert!(e < 2e-2, "{e}");
}

#[test]
fn bears_actor_loss_and_its_gradient_match_finite_differences_with_and_without_the_q_term() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (od, ad, rows, n, n_b) = (3, 2, 5, 4, 3);
    let mut actor = Mlp::new(&[od, 8, 8, 2 * ad], &mut rng);
    let critics = [
        Mlp::new(&[od + ad, 8, 8, 1], &mut rng),
        Mlp::new(&[od + ad, 8, 8, 1], &mut rng),
    ];
    let obs = gaussian(rows * od, 1.0, &mut rng);
    let eps = gaussian(rows * n * ad, 1.0, &mut rng);
    let behaviour = gaussian(rows * n_b * ad, 0.5, &mut rng);
    let (lagrange, sigma) = (1.7, 0.5);
    for with_q in [false, true] {
        let mut grad = Vec::new();
        let (loss, mmd) = bear_actor_loss_gradient(
            &actor, &critics, &obs, &eps, &behaviour, lagrange, sigma, with_q, &mut grad,
        );
        // The loss from its parts: the MMD per state and min_k Q_k at the first sample.
        let out = actor.forward(&obs, rows, &mut MlpTape::default()).to_vec();
        let mut direct_mmd = 0.0;
        let mut direct_q = 0.0;
        for b in 0..rows {
            let y: Vec<f32> = (0..n * ad)
                .map(|i| {
                    let j = i % ad;
                    let ls = out[b * 2 * ad + ad + j].clamp(-20.0, 2.0);
                    out[b * 2 * ad + j] + ls.exp() * eps[b * n * ad + i]
                })
                .collect();
            direct_mmd += laplacian_mmd(&behaviour[b * n_b * ad..(b + 1) * n_b * ad], &y, ad, sigma).0 / rows as f32;
            let mut sa = obs[b * od..(b + 1) * od].to_vec();
            sa.extend(y[..ad].iter().map(|u| u.tanh()));
            let q = critics
                .iter()
                .map(|c| c.forward(&sa, 1, &mut MlpTape::default())[0])
                .fold(f32::INFINITY, f32::min);
            direct_q += q / rows as f32;
        }
        assert!((mmd - direct_mmd).abs() < 1e-5);
        let direct = lagrange * direct_mmd - if with_q { direct_q } else { 0.0 };
        assert!((loss - direct).abs() < 1e-5, "{loss} vs {direct}");
        let sizes = actor.sizes.clone();
        let errors = finite_difference_errors(&mut actor.params, &grad, 1e-3, |p| {
            let a = Mlp {
                sizes: sizes.clone(),
                params: p.to_vec(),
            };
            bear_actor_loss_gradient(
                &a,
                &critics,
                &obs,
                &eps,
                &behaviour,
                lagrange,
                sigma,
                with_q,
                &mut Vec::new(),
            )
            .0
        });
        let e = p95(errors);
        assert!(e < 2e-2, "with_q {with_q}: {e}");
    }
}

#[test]
fn the_soft_clipped_double_q_target_is_lambda_min_plus_one_minus_lambda_max() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (od, ad, rows) = (2, 1, 6);
    let critics = QCritics::new(2, od, ad, 6, 1e-3, &mut rng);
    let sa = gaussian(rows * (od + ad), 1.0, &mut rng);
    let lambda = 0.75;
    let v = critics.soft_clipped_target(&sa, rows, lambda);
    let q: Vec<Vec<f32>> = critics
        .targets
        .iter()
        .map(|t| t.forward(&sa, rows, &mut MlpTape::default()).to_vec())
        .collect();
    for i in 0..rows {
        let (lo, hi) = (q[0][i].min(q[1][i]), q[0][i].max(q[1][i]));
        assert!((v[i] - (lambda * lo + (1.0 - lambda) * hi)).abs() < 1e-6);
    }
    assert_eq!(
        max_over_candidates(&[1.0, 3.0, 2.0, -1.0, -4.0, -2.0], 3),
        vec![3.0, -1.0]
    );
    assert_eq!(
        argmax_over_candidates(&[1.0, 3.0, 2.0, -1.0, -4.0, -2.0], 3),
        vec![1, 0]
    );
}

/// Small networks for the trainer tests.
fn small() -> ConstrainedBaselineConfig {
    ConstrainedBaselineConfig {
        hidden: 16,
        vae_hidden: 16,
        batch: 16,
        ..ConstrainedBaselineConfig::default()
    }
}

/// A one-step bandit: `s` in [-1, 1], logged actions near `0.3 s`, reward `-(a - 0.8)^2`.
fn bandit(rng: &mut ChaCha8Rng) -> Transitions {
    let mut t = Transitions::new(1, 1);
    for _ in 0..512 {
        let s = rand::Rng::gen_range(rng, -1.0f32..1.0);
        let a = (0.3 * s + 0.05 * standard_normal(rng)).clamp(-0.99, 0.99);
        t.push(&[s], &[a], -(a - 0.8) * (a - 0.8), &[s], true);
    }
    t
}

#[test]
fn bears_multiplier_rises_while_the_mmd_exceeds_epsilon_and_stays_in_its_bounds() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let data = bandit(&mut rng);
    let config = BearConfig {
        shared: small(),
        warm_start: 5,
        mmd_threshold: 1e-4,
        lagrange_learning_rate: 0.5,
        ..BearConfig::default()
    };
    let mut bear = Bear::new(1, 1, config, &mut rng);
    let mut last = bear.log_lagrange[0];
    for _ in 0..40 {
        let losses = bear.step(&data, &mut rng);
        assert!(losses.mmd > 1e-4, "a fresh actor is far from the data");
        assert!(losses.log_lagrange >= last, "{} after {last}", losses.log_lagrange);
        last = losses.log_lagrange;
    }
    assert_eq!(last, 10.0, "clipped at the upper bound");
    assert_eq!(bear.steps, 40);
}

#[test]
fn bcq_and_bear_are_deterministic_by_seed() {
    let data = bandit(&mut ChaCha8Rng::seed_from_u64(6));
    let run_bcq = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let config = BcqConfig {
            shared: ConstrainedBaselineConfig {
                learning_rate: 1e-3,
                ..small()
            },
            ..BcqConfig::default()
        };
        let mut bcq = Bcq::new(1, 1, config, &mut rng);
        let losses: Vec<_> = (0..20).map(|_| bcq.step(&data, &mut rng)).collect();
        (bcq.perturbation.params, bcq.critics.q.heads[1].params.clone(), losses)
    };
    let run_bear = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let config = BearConfig {
            shared: small(),
            warm_start: 10,
            ..BearConfig::default()
        };
        let mut bear = Bear::new(1, 1, config, &mut rng);
        let losses: Vec<_> = (0..20).map(|_| bear.step(&data, &mut rng)).collect();
        (bear.actor.params, losses)
    };
    assert_eq!(run_bcq(7), run_bcq(7));
    assert_ne!(run_bcq(7).0, run_bcq(8).0);
    assert_eq!(run_bear(7), run_bear(7));
    assert_ne!(run_bear(7).0, run_bear(8).0);
}

#[test]
fn a_ranked_policy_returns_the_candidate_its_critic_values_highest() {
    use bopah::rl::continuous::policy::{CandidateRanking, ContinuousPolicy, PolicyHead, RankingRule, Standardiser};
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let actor = Mlp::new(&[2, 6, 6, 4], &mut rng);
    let plain = ContinuousPolicy {
        actor,
        head: PolicyHead::TanhGaussian,
        observations: Standardiser {
            mean: vec![0.1, -0.2],
            std: vec![1.5, 0.5],
        },
        max_action: 2.0,
        ranking: None,
    };
    // A linear critic Q(s, a) = a_0 - a_1: the best candidate has the largest a_0 - a_1.
    let critic = Mlp {
        sizes: vec![4, 1],
        params: vec![0.0, 0.0, 1.0, -1.0, 0.0],
    };
    let ranked = ContinuousPolicy {
        ranking: Some(CandidateRanking {
            critic,
            more_critics: Vec::new(),
            candidates: 7,
            perturbation: None,
            rule: RankingRule::PolicyOwn,
        }),
        ..plain.clone()
    };
    let obs = [0.4, -1.1];
    for seed in 0..5 {
        let chosen = ranked.act(&obs, true, &mut ChaCha8Rng::seed_from_u64(seed)).action;
        // The same draws from the plain policy, ranked here.
        let mut draws = ChaCha8Rng::seed_from_u64(seed);
        let best = (0..7)
            .map(|_| plain.act(&obs, true, &mut draws).action)
            .max_by(|a, b| (a[0] - a[1]).total_cmp(&(b[0] - b[1])))
            .unwrap();
        assert_eq!(chosen, best, "seed {seed}");
    }
    // Its mean mode is the plain mean action, with the plain density.
    let mut r = ChaCha8Rng::seed_from_u64(0);
    assert_eq!(ranked.act(&obs, false, &mut r), plain.act(&obs, false, &mut r));
}

#[test]
fn a_ranked_vae_policy_perturbs_its_decoded_candidates_before_ranking_them() {
    use bopah::rl::continuous::policy::{CandidateRanking, ContinuousPolicy, PolicyHead, RankingRule, Standardiser};
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    // A decoder [s (2), z (2)] -> a (1) and a perturbation network [s, a] -> f (1).
    let plain = ContinuousPolicy {
        actor: Mlp::new(&[4, 6, 1], &mut rng),
        head: PolicyHead::VaeDecoder { latent_dim: 2 },
        observations: Standardiser {
            mean: vec![0.0, 0.5],
            std: vec![2.0, 1.0],
        },
        max_action: 2.0,
        ranking: None,
    };
    let perturbation = Mlp::new(&[3, 5, 1], &mut rng);
    let phi = 0.3;
    // Q(s, a) = -a: the best candidate is the smallest perturbed action.
    let critic = Mlp {
        sizes: vec![3, 1],
        params: vec![0.0, 0.0, -1.0, 0.0],
    };
    let ranked = ContinuousPolicy {
        ranking: Some(CandidateRanking {
            critic,
            more_critics: Vec::new(),
            candidates: 6,
            perturbation: Some((perturbation.clone(), phi)),
            rule: RankingRule::PolicyOwn,
        }),
        ..plain.clone()
    };
    let obs = [1.0f32, -0.5];
    let s = [0.5f32, -1.0]; // standardised
    for seed in 0..5 {
        let chosen = ranked.act(&obs, true, &mut ChaCha8Rng::seed_from_u64(seed)).action[0];
        let mut draws = ChaCha8Rng::seed_from_u64(seed);
        let best = (0..6)
            .map(|_| {
                let a = plain.act(&obs, true, &mut draws).action[0] / 2.0;
                let (moved, _) = perturbed_actions(&perturbation, &[s[0], s[1], a], 1, 1, phi);
                2.0 * moved[0]
            })
            .fold(f32::INFINITY, f32::min);
        assert!((chosen - best).abs() < 1e-5, "seed {seed}: {chosen} vs {best}");
    }
}

#[test]
fn a_best_of_n_policy_samples_from_pi_and_ranks_its_draws_by_the_mean_of_its_heads() {
    use bopah::rl::continuous::policy::{CandidateRanking, ContinuousPolicy, PolicyHead, RankingRule, Standardiser};
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let plain = ContinuousPolicy {
        actor: Mlp::new(&[2, 8, 2], &mut rng),
        head: PolicyHead::TanhGaussian,
        observations: Standardiser {
            mean: vec![0.3, -0.1],
            std: vec![1.2, 0.8],
        },
        max_action: 2.0,
        ranking: None,
    };
    // Three Q heads on [s (2), a (1)]: the first prefers large actions, the mean of the three
    // small ones, so the mean, not the first head, must pick the candidate.
    let linear = |w_a: f32| Mlp {
        sizes: vec![3, 1],
        params: vec![0.2, -0.1, w_a, 0.0],
    };
    let heads = [linear(1.0), linear(-3.0), Mlp::new(&[3, 6, 1], &mut rng)];
    let ranked = ContinuousPolicy {
        ranking: Some(CandidateRanking {
            critic: heads[0].clone(),
            more_critics: heads[1..].to_vec(),
            candidates: 10,
            perturbation: None,
            rule: RankingRule::BestOfN,
        }),
        ..plain.clone()
    };
    let obs = [0.7f32, 0.2];
    let s: Vec<f32> = obs
        .iter()
        .zip([0.3f32, -0.1])
        .zip([1.2f32, 0.8])
        .map(|((x, m), d)| (x - m) / d)
        .collect();
    let mean_q = |a: f32| {
        heads
            .iter()
            .map(|h| h.forward(&[s[0], s[1], a], 1, &mut MlpTape::default())[0])
            .sum::<f32>()
            / 3.0
    };
    let mut differs = 0;
    for seed in 0..8 {
        let chosen = ranked.best_of_n(&obs, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap()[0];
        let mut draws = ChaCha8Rng::seed_from_u64(seed);
        let candidates: Vec<f32> = (0..10).map(|_| plain.act(&obs, true, &mut draws).action[0]).collect();
        let best = candidates
            .iter()
            .copied()
            .max_by(|a, b| mean_q(a / 2.0).total_cmp(&mean_q(b / 2.0)))
            .unwrap();
        assert!((chosen - best).abs() < 1e-6, "seed {seed}: {chosen} vs {best}");
        let by_first = candidates
            .iter()
            .copied()
            .max_by(|a, b| {
                let q = |x: f32| heads[0].forward(&[s[0], s[1], x / 2.0], 1, &mut MlpTape::default())[0];
                q(*a).total_cmp(&q(*b))
            })
            .unwrap();
        differs += usize::from(by_first != best);
        // Sampling stays a draw from pi: the ranking is a second yardstick, not the rule.
        let mut r1 = ChaCha8Rng::seed_from_u64(seed);
        let mut r2 = ChaCha8Rng::seed_from_u64(seed);
        assert_eq!(ranked.act(&obs, true, &mut r1), plain.act(&obs, true, &mut r2));
    }
    assert!(
        differs > 0,
        "the mean of the heads ranks differently from the first head somewhere"
    );
    assert_eq!(plain.best_of_n(&obs, &mut rng), None, "no ranking, no best-of-n");
}
