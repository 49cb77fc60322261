//! Behaviour data: episodes of a stochastic policy on Pendulum, with terminal and timeout kept
//! apart (Pendulum only times out).

use rand::Rng;

use super::sac::{pendulum_observation, Sac};
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion, MAX_TORQUE};

/// One logged step; the action in environment units (torque in [-2, 2]).
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousStep {
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: f32,
    pub next_state: Vec<f32>,
    pub terminal: bool,
    pub timeout: bool,
}

/// Run `episodes` full episodes with the agent's stochastic policy.
pub fn collect_pendulum(
    agent: &Sac,
    version: PendulumVersion,
    episodes: usize,
    rng: &mut impl Rng,
) -> Vec<Vec<ContinuousStep>> {
    (0..episodes)
        .map(|_| {
            let mut env = Pendulum::reset(version, rng);
            let mut steps = Vec::new();
            loop {
                let obs = pendulum_observation(&env);
                let a = agent.act(&obs, true, rng)[0];
                let u = (f64::from(a) * MAX_TORQUE) as f32;
                let step = env.step(f64::from(u));
                steps.push(ContinuousStep {
                    state: obs.to_vec(),
                    action: vec![u],
                    reward: step.reward as f32,
                    next_state: pendulum_observation(&env).to_vec(),
                    terminal: step.terminal,
                    timeout: step.timeout,
                });
                if step.terminal || step.timeout {
                    return steps;
                }
            }
        })
        .collect()
}
