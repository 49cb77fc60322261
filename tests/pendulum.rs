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
