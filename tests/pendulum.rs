//! Pendulum v0 and v1 against rollouts computed independently (Python's math module, the
//! equations of Gymnasium's `pendulum.py`), from a state where the velocity clips, so
//! that the two versions part.

use bopah::rl::envs::pendulum::{angle_normalize, Pendulum, PendulumVersion, HORIZON};
use rand::SeedableRng;

const ACTIONS: [f64; 5] = [2.5, 2.0, -0.7, 1.0, 0.0];

/// `[cos th, sin th, thdot, reward]` after each step from th = 1.2, thdot = 7.9.
const V0: [[f64; 4]; 5] = [
    [-0.074087194617939, 0.9972517674056254, 8.0, -7.6850000000000005],
    [-0.5025554525974941, 0.8645449768893043, 8.0, -9.109865324586783],
    [-0.8155751890881965, 0.5786511133176472, 8.0, -10.799360340351651],
    [-0.9824034561183105, 0.18677111502263608, 8.0, -12.774195391867343],
    [-0.9760870433086375, -0.2173800448178305, 8.0, -15.124451561727316],
];
const V1: [[f64; 4]; 5] = [
    [-0.029199522301288815, 0.9995736030415051, 8.0, -7.6850000000000005],
    [-0.4161468365471424, 0.9092974268256817, 8.0, -8.963999999999999],
    [-0.7373937155412454, 0.675463180551151, 8.0, -10.40049],
    [-0.9422223406686581, 0.3349881501559051, 8.0, -12.161000000000001],
    [-0.9982947757947531, -0.05837414342757964, 8.0, -14.239999999999998],
];

fn check(version: PendulumVersion, expected: &[[f64; 4]; 5]) {
    let mut env = Pendulum::at(version, 1.2, 7.9);
    for (t, (u, want)) in ACTIONS.iter().zip(expected).enumerate() {
        let step = env.step(*u);
        let got = [
            step.observation[0],
            step.observation[1],
            step.observation[2],
            step.reward,
        ];
        for k in 0..4 {
            assert!(
                (got[k] - want[k]).abs() < 1e-9,
                "{version:?} step {t} entry {k}: {} vs {}",
                got[k],
                want[k]
            );
        }
        assert!(!step.terminal && !step.timeout);
    }
}

#[test]
fn pendulum_v1_integrates_the_clipped_velocity() {
    check(PendulumVersion::V1, &V1);
}

#[test]
fn pendulum_v0_integrates_the_unclipped_velocity() {
    check(PendulumVersion::V0, &V0);
}

#[test]
fn angles_wrap_like_python_and_episodes_time_out_after_200_steps() {
    assert!((angle_normalize(4.0) - -2.2831853071795862).abs() < 1e-15);
    assert!((angle_normalize(-7.0) - -0.7168146928204138).abs() < 1e-15);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut env = Pendulum::reset(PendulumVersion::V1, &mut rng);
    assert!(env.theta.abs() <= std::f64::consts::PI && env.theta_dot.abs() <= 1.0);
    let ends: Vec<bool> = (0..HORIZON).map(|_| env.step(0.3).timeout).collect();
    assert!(ends[..HORIZON - 1].iter().all(|t| !t) && ends[HORIZON - 1]);
}

/// The evaluation over the `Environment` trait gives on Pendulum exactly what rollouts from
/// `Pendulum::reset` starts give, the starts drawn first from the same generator and shared by
/// both yardsticks: the Figure 2 runs kept before it keep their meaning.
#[test]
fn the_evaluation_in_any_environment_is_pendulum_evaluation_on_pendulum() {
    use bopah::rl::continuous::mlp::Mlp;
    use bopah::rl::continuous::policy::{CandidateRanking, ContinuousPolicy, PolicyHead, RankingRule, Standardiser};
    use bopah::rl::metrics::summarise;
    use bopah::training::continuous::evaluate_in;
    use rand_chacha::ChaCha8Rng;
    let mut init = ChaCha8Rng::seed_from_u64(4);
    let policy = ContinuousPolicy {
        actor: Mlp::new(&[3, 8, 8, 2], &mut init),
        head: PolicyHead::TanhGaussian,
        observations: Standardiser {
            mean: vec![0.0, 0.1, -0.3],
            std: vec![0.7, 0.7, 2.0],
        },
        max_action: 2.0,
        ranking: Some(CandidateRanking {
            critic: Mlp::new(&[4, 8, 1], &mut init),
            more_critics: Vec::new(),
            candidates: 5,
            perturbation: None,
            rule: RankingRule::PolicyOwn,
        }),
    };
    let rollout = |start: Pendulum, act: &mut dyn FnMut(&[f32]) -> f32| {
        let (mut env, mut total) = (start, 0.0);
        loop {
            let obs = env.observation().map(|x| x as f32);
            let step = env.step(f64::from(act(&obs)));
            total += step.reward;
            if step.terminal || step.timeout {
                return total;
            }
        }
    };
    for version in [PendulumVersion::V0, PendulumVersion::V1] {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let got = evaluate_in(&policy, &mut Pendulum::at(version, 0.0, 0.0), 6, &mut rng);
        let mut oracle = ChaCha8Rng::seed_from_u64(11);
        let starts: Vec<Pendulum> = (0..6).map(|_| Pendulum::reset(version, &mut oracle)).collect();
        let by_mean: Vec<f64> = starts
            .iter()
            .map(|s| rollout(*s, &mut |o| policy.mean_action(o, &mut oracle)[0]))
            .collect();
        let best: Vec<f64> = starts
            .iter()
            .map(|s| rollout(*s, &mut |o| policy.best_of_n(o, &mut oracle).unwrap()[0]))
            .collect();
        let (m, b) = (summarise(&by_mean), summarise(&best));
        assert_eq!(
            (got.mean_action.mean, got.mean_action.std_error),
            (m.mean, m.standard_error)
        );
        let got_best = got.best_of_n.expect("a ranked policy");
        assert_eq!((got_best.mean, got_best.std_error), (b.mean, b.standard_error));
        // The generator ends where the oracle's does: the next evaluation draws the same starts.
        assert_eq!(rand::RngCore::next_u64(&mut rng), rand::RngCore::next_u64(&mut oracle));
        assert!(m.standard_error > 0.0, "different starts give different returns");
    }
}
