//! Off-policy estimators against hand-computed values and a simulation with a known answer.

use bopah::rl::off_policy::{off_policy_estimate, LoggedDecision};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn d(reward: f64, target_prob: f64, behaviour_prob: f64) -> LoggedDecision {
    LoggedDecision {
        reward,
        target_prob,
        behaviour_prob,
    }
}

#[test]
fn estimates_match_hand_computed_values() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    // One-step episodes: weights 2 and 1/3.
    let e = off_policy_estimate(&[vec![d(1.0, 0.8, 0.4)], vec![d(0.0, 0.2, 0.6)]], 0.9, 50, &mut rng);
    assert!((e.pdis - 1.0).abs() < 1e-12);
    assert!((e.wpdis - 6.0 / 7.0).abs() < 1e-12);
    assert!((e.effective_sample_size - 49.0 / 37.0).abs() < 1e-12);
    // Unequal lengths: the ended episode keeps its weight and earns 0; gamma 0.5.
    let e = off_policy_estimate(
        &[vec![d(1.0, 0.8, 0.4), d(1.0, 0.25, 0.5)], vec![d(0.0, 0.5, 0.5)]],
        0.5,
        50,
        &mut rng,
    );
    assert!((e.pdis - 1.25).abs() < 1e-12, "{}", e.pdis);
    assert!((e.wpdis - (2.0 / 3.0 + 0.25)).abs() < 1e-12, "{}", e.wpdis);
    assert!(e.wpdis_ci_low <= e.wpdis_ci_high);
}

#[test]
fn on_policy_data_gives_the_average_discounted_return() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let episodes: Vec<Vec<LoggedDecision>> = (0..30)
        .map(|i| {
            (0..(i % 5 + 1))
                .map(|t| d((i * 7 + t) as f64 % 3.0, 0.3, 0.3))
                .collect()
        })
        .collect();
    let mean: f64 = episodes
        .iter()
        .map(|e| {
            e.iter()
                .enumerate()
                .map(|(t, s)| 0.9f64.powi(t as i32) * s.reward)
                .sum::<f64>()
        })
        .sum::<f64>()
        / 30.0;
    let e = off_policy_estimate(&episodes, 0.9, 100, &mut rng);
    assert!((e.pdis - mean).abs() < 1e-12 && (e.wpdis - mean).abs() < 1e-12);
    assert!((e.effective_sample_size - 30.0).abs() < 1e-9);
}

#[test]
fn pdis_is_unbiased_and_the_interval_covers_the_true_value() {
    // A bandit played for 3 steps: reward 1 for action 1; mu = (0.7, 0.3), pi = (0.2, 0.8).
    let (mu, pi, gamma) = ([0.7, 0.3], [0.2, 0.8], 0.9f64);
    let truth = 0.8 * (1.0 + gamma + gamma * gamma);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let episodes: Vec<Vec<LoggedDecision>> = (0..20_000)
        .map(|_| {
            (0..3)
                .map(|_| {
                    let a = usize::from(rng.gen::<f64>() >= mu[0]);
                    d(a as f64, pi[a], mu[a])
                })
                .collect()
        })
        .collect();
    let e = off_policy_estimate(&episodes, gamma, 200, &mut rng);
    assert!((e.pdis - truth).abs() < 0.05, "PDIS {} vs {truth}", e.pdis);
    assert!(
        e.wpdis_ci_low < truth && truth < e.wpdis_ci_high,
        "[{}, {}] vs {truth}",
        e.wpdis_ci_low,
        e.wpdis_ci_high
    );
    assert!(e.effective_sample_size < 20_000.0 && e.effective_sample_size > 100.0);
}

/// Continuous trajectories: log density ratios that sum far beyond f64's range still give
/// WPDIS (only differences of log weights matter), and a constant added to every reward shifts
/// WPDIS by that constant's discounted sum, whatever the policy.
#[test]
fn weighted_per_decision_estimate_survives_huge_log_ratios_and_is_shift_equivariant() {
    use bopah::rl::off_policy::{effective_sample_size, weighted_per_decision_estimate};
    let gamma = 0.9;
    let rewards = vec![vec![-1.0, -2.0, -3.0], vec![-5.0, -6.0, -7.0]];
    // Trajectory 0 outweighs trajectory 1 by e^800 from its first step on.
    let ratios = vec![vec![800.0, 0.5, -0.5], vec![0.0, 0.0, 0.0]];
    let (wpdis, ess) = weighted_per_decision_estimate(&rewards, &ratios, gamma);
    let own = -1.0 - 2.0 * gamma - 3.0 * gamma * gamma;
    assert!((wpdis - own).abs() < 1e-12, "{wpdis} vs {own}");
    assert!((ess - 1.0).abs() < 1e-12, "{ess}");
    // Moderate ratios: the estimate agrees with the tabular entry point's WPDIS.
    let ratios = vec![vec![0.3, -0.2, 0.1], vec![-0.4, 0.6, 0.0]];
    let (wpdis, _) = weighted_per_decision_estimate(&rewards, &ratios, gamma);
    let logged: Vec<Vec<LoggedDecision>> = rewards
        .iter()
        .zip(&ratios)
        .map(|(rs, ls)| rs.iter().zip(ls).map(|(&r, &l)| d(r, l.exp(), 1.0)).collect())
        .collect();
    let tabular = off_policy_estimate(&logged, gamma, 0, &mut ChaCha8Rng::seed_from_u64(0)).wpdis;
    assert!((wpdis - tabular).abs() < 1e-12, "{wpdis} vs {tabular}");
    let shift = 4.0;
    let shifted: Vec<Vec<f64>> = rewards
        .iter()
        .map(|rs| rs.iter().map(|r| r + shift).collect())
        .collect();
    let (moved, _) = weighted_per_decision_estimate(&shifted, &ratios, gamma);
    let expected = wpdis + shift * (1.0 + gamma + gamma * gamma);
    assert!((moved - expected).abs() < 1e-12, "{moved} vs {expected}");
    assert!((effective_sample_size(&[0.0, 0.0, 0.0]) - 3.0).abs() < 1e-12);
    assert!((effective_sample_size(&[0.0, f64::NEG_INFINITY]) - 1.0).abs() < 1e-12);
    assert_eq!(effective_sample_size(&[f64::NEG_INFINITY]), 0.0);
}
