//! Behaviour data: episodes of a stochastic policy in an environment (Pendulum, or a MuJoCo
//! task), with terminal and timeout kept apart (Pendulum only times out); and the same
//! policy's mean action, as evaluations act.

use rand::Rng;

use super::sac::{as_f32, Sac};
use crate::rl::envs::environment::Environment;
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion};

/// One logged step; the action in environment units (Pendulum: torque in [-2, 2]).
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousStep {
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: f32,
    pub next_state: Vec<f32>,
    pub terminal: bool,
    pub timeout: bool,
}

/// Run `episodes` full episodes on Pendulum; see [`collect_episodes`].
pub fn collect_pendulum(
    agent: &Sac,
    version: PendulumVersion,
    episodes: usize,
    stochastic: bool,
    rng: &mut impl Rng,
) -> Vec<Vec<ContinuousStep>> {
    collect_episodes(agent, &mut Pendulum::at(version, 0.0, 0.0), episodes, stochastic, rng)
}

/// Run `episodes` full episodes in `env` with the agent's policy: sampled when `stochastic`,
/// else the mean action (tanh of the Gaussian mean), which is how true-return evaluations act.
/// Actions are logged in the environment's units, as f32, and the environment is stepped with
/// exactly the logged values.
pub fn collect_episodes<R: Rng>(
    agent: &Sac,
    env: &mut dyn Environment,
    episodes: usize,
    stochastic: bool,
    rng: &mut R,
) -> Vec<Vec<ContinuousStep>> {
    let scale = env.max_action();
    (0..episodes)
        .map(|_| {
            let mut obs = as_f32(&env.reset(rng));
            let mut steps = Vec::new();
            loop {
                let a = agent.act(&obs, stochastic, rng);
                let action: Vec<f32> = a.iter().map(|&a| (f64::from(a) * scale) as f32).collect();
                let step = env.step(&action.iter().map(|&u| f64::from(u)).collect::<Vec<f64>>());
                let next = as_f32(&step.observation);
                steps.push(ContinuousStep {
                    state: std::mem::replace(&mut obs, next.clone()),
                    action,
                    reward: step.reward as f32,
                    next_state: next,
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

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::rl::continuous::sac::SacConfig;
    use crate::rl::envs::pendulum::MAX_TORQUE;

    #[test]
    fn mean_action_episodes_act_by_the_tanh_of_the_mean_and_sampled_ones_do_not() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let agent = Sac::new(3, 1, SacConfig::default(), &mut rng);
        let by_mean = |e: &[ContinuousStep]| {
            e.iter()
                .map(|s| (f64::from(agent.distribution(&s.state).0[0].tanh()) * MAX_TORQUE) as f32)
                .collect::<Vec<f32>>()
        };
        let taken = |e: &[ContinuousStep]| e.iter().map(|s| s.action[0]).collect::<Vec<f32>>();
        let mean = collect_pendulum(&agent, PendulumVersion::V1, 2, false, &mut rng);
        let sampled = collect_pendulum(&agent, PendulumVersion::V1, 2, true, &mut rng);
        for e in &mean {
            assert_eq!(e.len(), 200);
            assert_eq!(taken(e), by_mean(e));
        }
        for e in &sampled {
            let differs = taken(e)
                .iter()
                .zip(by_mean(e))
                .filter(|(a, m)| (*a - m).abs() > 1e-3)
                .count();
            assert!(
                differs > 190,
                "sampled actions equal the mean at {} of 200 steps",
                200 - differs
            );
        }
    }
}
