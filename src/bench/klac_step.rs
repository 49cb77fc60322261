//! `bopah bench klac-step`: the speed of one whole KLAC training step (behaviour model, both
//! critics' Q ensembles and V nets with the gradient penalty, actor) on Pendulum transitions
//! from a uniformly random policy, one thread.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::rl::continuous::ac_bopah::{AcBopah, AcBopahConfig, Transitions};
use crate::rl::continuous::sac::pendulum_observation;
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion, MAX_TORQUE};

#[derive(Debug, Clone, Serialize)]
pub struct KlacStepReport {
    pub steps: usize,
    pub hidden: usize,
    pub heads: usize,
    pub batch: usize,
    /// Median over repeats.
    pub steps_per_second: f64,
    pub milliseconds_per_step: f64,
}

/// Random-policy Pendulum transitions (`episodes` x 200).
pub fn random_pendulum(episodes: usize, rng: &mut ChaCha8Rng) -> Transitions {
    let mut d = Transitions::new(3, 1);
    for _ in 0..episodes {
        let mut env = Pendulum::reset(PendulumVersion::V1, rng);
        loop {
            let obs = pendulum_observation(&env);
            let a: f32 = rng.gen_range(-0.99..0.99);
            let step = env.step(f64::from(a) * MAX_TORQUE);
            d.push(
                &obs,
                &[a],
                step.reward as f32,
                &pendulum_observation(&env),
                step.terminal,
            );
            if step.timeout {
                break;
            }
        }
    }
    d
}

pub fn run(steps: usize, repeats: usize, seed: u64) -> KlacStepReport {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = random_pendulum(50, &mut rng);
    let config = AcBopahConfig::default();
    let mut agent = AcBopah::klac(3, 1, 1.0, config.clone(), &mut rng);
    let none = Transitions::default();
    for _ in 0..10 {
        agent.step(&data, &none, &[], &mut rng);
    }
    let mut rates: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..steps {
                agent.step(&data, &none, &[], &mut rng);
            }
            steps as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    let rate = rates[rates.len() / 2];
    KlacStepReport {
        steps,
        hidden: config.hidden,
        heads: config.heads,
        batch: config.batch,
        steps_per_second: rate,
        milliseconds_per_step: 1e3 / rate,
    }
}
