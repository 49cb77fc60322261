//! How hard the gradient penalty binds (`rl::continuous::penalty_binding`): the input-gradient
//! norms against central finite differences of the network in f64, the pooled fraction above
//! the threshold and the median ratio against a direct count, and a job's curve reading it for
//! every critic (none above a threshold no gradient reaches, all above one every gradient
//! passes; KLAC has no valid critic), and the job's cautions from it. Beside it the reward
//! critic's values against the returns its rewards allow (`rl::continuous::critic_values`): the
//! bounds of a job's reading against the data's own rewards, and its caution where every
//! reward is 0 (so every nonzero value is outside).

use std::ops::ControlFlow;

use bopah::data::continuous::ContinuousDataset;
use bopah::data::continuous_params::{continuous_job_spec, takes_parameter};
use bopah::rl::continuous::behaviour_data::behaviour_episodes;
use bopah::rl::continuous::mlp::{Mlp, MlpTape};
use bopah::rl::continuous::penalty_binding::{input_gradient_norms, penalty_binding};
use bopah::rl::envs::pendulum::PendulumVersion;
use bopah::training::cautions::{cautions, penalty_cautions, CautionCode};
use bopah::training::continuous::{run_continuous_job, Checkpointing, ContinuousReport};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

/// The sum of `net`'s outputs at one row, in f64 from its f32 forward pass.
fn output_sum(net: &Mlp, row: &[f32]) -> f64 {
    let mut tape = MlpTape::default();
    net.forward(row, 1, &mut tape).iter().map(|&v| f64::from(v)).sum()
}

#[test]
fn norms_match_finite_differences_and_the_binding_matches_a_direct_count() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (d_in, rows) = (4, 9);
    let nets: Vec<Mlp> = (0..2).map(|_| Mlp::new(&[d_in, 16, 16, 3], &mut rng)).collect();
    let x: Vec<f32> = (0..rows * d_in).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let mut all = Vec::new();
    for net in &nets {
        let norms = input_gradient_norms(net, &x, rows);
        assert_eq!(norms.len(), rows);
        for (b, &norm) in norms.iter().enumerate() {
            let row = &x[b * d_in..(b + 1) * d_in];
            let fd: f64 = (0..d_in)
                .map(|i| {
                    let h = 1e-3f32;
                    let (mut up, mut down) = (row.to_vec(), row.to_vec());
                    up[i] += h;
                    down[i] -= h;
                    ((output_sum(net, &up) - output_sum(net, &down)) / (2.0 * f64::from(h))).powi(2)
                })
                .sum::<f64>()
                .sqrt();
            // A ReLU network is piecewise linear: the difference is exact unless a unit flips
            // inside the step, and f32 rounding of the outputs is ~1e-7 / 2e-3.
            assert!((norm - fd).abs() < 1e-3 * (1.0 + fd), "row {b}: {norm} vs {fd}");
            all.push(norm);
        }
    }
    let mut sorted = all.clone();
    sorted.sort_by(f64::total_cmp);
    // A threshold between the 5th and 6th of the 18 norms: 13 of 18 above it.
    let threshold = ((sorted[4] + sorted[5]) / 2.0) as f32;
    let reading = penalty_binding(&nets, &x, rows, threshold).expect("rows and networks");
    let above = all.iter().filter(|&&n| n > f64::from(threshold)).count();
    assert_eq!(above, 13);
    assert!((reading.above_threshold - 13.0 / 18.0).abs() < 1e-12);
    let median = (sorted[8] + sorted[9]) / 2.0 / f64::from(threshold);
    assert!((reading.median_norm_ratio - median).abs() < 1e-9 * median);
    assert!(penalty_binding(&nets, &[], 0, threshold).is_none());
    assert!(penalty_binding(&[], &x, rows, threshold).is_none());
}

fn pendulum_data() -> ContinuousDataset {
    ContinuousDataset::from_collected(&behaviour_episodes(PendulumVersion::V1, 200, 5, 3).episodes)
}

fn run(algorithm: &str, lipschitz: f64) -> ContinuousReport {
    run_on(&pendulum_data(), algorithm, lipschitz)
}

fn run_on(data: &ContinuousDataset, algorithm: &str, lipschitz: f64) -> ContinuousReport {
    let params: Value = json!({"steps": 40, "batch_size": 16, "hidden": 12, "heads": 2, "kl_hidden": 16,
        "h_f": 10, "hypergradient_warmup": 20, "hypergradient_actions": 3, "hypergradient_trajectories": 1,
        "centres": 3, "checkpoint_interval": 0, "eval_interval": 20, "lipschitz": lipschitz});
    let algorithm = algorithm.parse().unwrap();
    let params: serde_json::Map<String, Value> = params
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| takes_parameter(algorithm, k))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let spec = continuous_job_spec(algorithm, &Value::Object(params), data.episodes.len()).unwrap();
    run_continuous_job(
        data,
        &spec,
        2,
        &mut |_| ControlFlow::Continue(()),
        Checkpointing::default(),
    )
    .unwrap()
}

#[test]
fn a_job_reads_the_binding_of_every_critic_at_each_evaluation() {
    for (lipschitz, want) in [(1e9, 0.0), (1e-9, 1.0)] {
        let report = run("ac-bopah", lipschitz);
        assert_eq!(report.validation_curve.len(), 2, "evaluations at steps 20 and 40");
        // The result's cautions: one per critic where every sample binds, none where none does.
        let dim = report.policy.observation_dim() + report.policy.action_dim();
        let c = penalty_cautions(&report.validation_curve, lipschitz, dim);
        assert_eq!(c.len(), if want == 1.0 { 3 } else { 0 }, "{c:?}");
        assert!(c
            .iter()
            .all(|c| c.code == CautionCode::GradientPenaltyBinds && c.message.contains("100%")));
        for point in &report.validation_curve {
            let reading = point.gradient_penalty.expect("AC-BOPAH's critics are penalised");
            for (critic, binding) in [("reward", reading.reward), ("kl", reading.kl), ("valid", reading.valid)] {
                let binding = binding.unwrap_or_else(|| panic!("{critic} read"));
                assert_eq!(binding.above_threshold, want, "{critic} at L = {lipschitz}");
                assert!(binding.median_norm_ratio > 0.0 && binding.median_norm_ratio.is_finite());
            }
        }
    }
    let klac = run("klac", 30.0);
    let reading = klac.validation_curve[0]
        .gradient_penalty
        .expect("KLAC's critics are penalised");
    assert!(reading.reward.is_some() && reading.kl.is_some());
    assert!(reading.valid.is_none(), "KLAC has no valid critic");
    let bc = run("bc", 30.0);
    assert!(bc.validation_curve.iter().all(|p| p.gradient_penalty.is_none()));
}

#[test]
fn a_job_reads_its_reward_critics_values_against_the_returns_its_rewards_allow() {
    let data = pendulum_data();
    let rewards: Vec<f64> = data
        .episodes
        .iter()
        .flat_map(|e| e.steps.iter().map(|s| s.reward))
        .collect();
    // Pendulum's rewards are all at most 0: the returns lie in [min r / (1 - gamma), 0].
    let low = rewards.iter().copied().fold(f64::INFINITY, f64::min) / (1.0 - 0.99);
    for algorithm in ["klac", "ac-bopah", "bcq", "bear"] {
        let report = run_on(&data, algorithm, 30.0);
        assert_eq!(
            report.validation_curve.len(),
            2,
            "{algorithm}: a reading at steps 20 and 40"
        );
        for point in &report.validation_curve {
            let v = point
                .critic_values
                .unwrap_or_else(|| panic!("{algorithm} read at {}", point.step));
            // KLAC and AC-BOPAH train on the 80% split, whose extremes may differ slightly.
            assert!(
                v.high_bound == 0.0 && v.low_bound >= low - 1e-6 && v.low_bound < 0.8 * low,
                "{algorithm}: {v:?}"
            );
            assert!(
                v.mean.is_finite() && (0.0..=1.0).contains(&v.out_of_bounds()),
                "{algorithm}: {v:?}"
            );
        }
    }
    assert!(
        run_on(&data, "bc", 30.0).validation_curve.is_empty(),
        "BC has no critic"
    );
    // With every reward 0 the only return is 0: every value a critic gives is outside.
    let mut zero = data.clone();
    for s in zero.episodes.iter_mut().flat_map(|e| e.steps.iter_mut()) {
        s.reward = 0.0;
    }
    for algorithm in ["klac", "bear"] {
        let report = run_on(&zero, algorithm, 30.0);
        let v = report
            .validation_curve
            .last()
            .and_then(|p| p.critic_values)
            .expect("read");
        assert_eq!((v.low_bound, v.high_bound), (0.0, 0.0));
        assert_eq!(v.out_of_bounds(), 1.0, "{algorithm}: {v:?}");
        let dim = report.policy.observation_dim() + report.policy.action_dim();
        let c = cautions(&report, 30.0, dim);
        assert!(
            c.iter()
                .any(|c| c.code == CautionCode::CriticValuesOutOfRange && c.message.contains("100%")),
            "{algorithm}: {c:?}"
        );
    }
}
