//! The logged data of the continuous experiments: a behaviour policy (the project's SAC, trained
//! online on Pendulum or a MuJoCo task for a given number of steps, so that it is clearly
//! sub-optimal), then
//! episodes of its stochastic policy, and what that policy is worth (its sampled return and the
//! return of its mean action, each from an RNG stream of its own).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::collect::{collect_episodes, ContinuousStep};
use super::sac::{train_online, SacConfig};
use crate::rl::envs::environment::Environment;
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion};
use crate::rl::metrics::summarise;

/// Episodes of the behaviour policy's mean action run to measure it, from starts of their own
/// RNG stream so that the logged data does not depend on them.
pub const MEAN_ACTION_EPISODES: usize = 100;

/// The behaviour data and what its policy is worth.
#[derive(Debug, Clone)]
pub struct BehaviourData {
    /// The logged episodes, of SAC's stochastic policy.
    pub episodes: Vec<Vec<ContinuousStep>>,
    /// Mean and std of the logged episodes' undiscounted return.
    pub return_mean: f64,
    pub return_std: f64,
    /// Mean and standard error of the return of SAC's mean action over
    /// `MEAN_ACTION_EPISODES` episodes: the behaviour acting as true-return evaluations act
    /// (every trained policy is evaluated by its mean or ranked action, not by sampling).
    pub mean_action_return: (f64, f64),
    /// Returns of SAC's training episodes (the learning curve up to the checkpoint).
    pub training_returns: Vec<f64>,
}

/// The behaviour data on Pendulum; see [`behaviour_episodes_in`].
pub fn behaviour_episodes(
    version: PendulumVersion,
    behaviour_steps: usize,
    episodes: usize,
    seed: u64,
) -> BehaviourData {
    behaviour_episodes_in(&mut Pendulum::at(version, 0.0, 0.0), behaviour_steps, episodes, seed)
}

/// The behaviour data in `env`: SAC trained for `behaviour_steps`, then `episodes` episodes of
/// its stochastic policy, with their return, SAC's training-episode returns and the return of
/// its mean action.
pub fn behaviour_episodes_in(
    env: &mut dyn Environment,
    behaviour_steps: usize,
    episodes: usize,
    seed: u64,
) -> BehaviourData {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut training_returns = Vec::new();
    let agent = train_online(env, behaviour_steps, SacConfig::default(), &mut rng, &mut |_, r| {
        training_returns.push(r)
    });
    let episodes = collect_episodes(&agent, env, episodes, true, &mut rng);
    let (return_mean, return_std) = mean_and_std(&returns(&episodes));
    let mut mean_action_rng = ChaCha8Rng::seed_from_u64(seed);
    mean_action_rng.set_stream(1);
    let by_mean = returns(&collect_episodes(
        &agent,
        env,
        MEAN_ACTION_EPISODES,
        false,
        &mut mean_action_rng,
    ));
    // The standard error from the sample variance, as the trained policies' evaluations report it.
    let by_mean = summarise(&by_mean);
    BehaviourData {
        episodes,
        return_mean,
        return_std,
        mean_action_return: (by_mean.mean, by_mean.standard_error),
        training_returns,
    }
}

fn returns(episodes: &[Vec<ContinuousStep>]) -> Vec<f64> {
    episodes
        .iter()
        .map(|e| e.iter().map(|s| f64::from(s.reward)).sum())
        .collect()
}

/// Mean and population standard deviation (the behaviour's std as reported before).
fn mean_and_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    (
        mean,
        (xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n).sqrt(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::continuous::collect::collect_pendulum;
    use crate::rl::continuous::sac::train_on_pendulum;

    /// Measuring the mean action takes nothing from the data's RNG: the logged episodes are
    /// those of training and collecting alone, and the mean-action return is that of episodes
    /// run by the mean from the second stream.
    #[test]
    fn the_mean_action_measurement_leaves_the_logged_data_unchanged() {
        let data = behaviour_episodes(PendulumVersion::V1, 300, 3, 7);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let agent = train_on_pendulum(PendulumVersion::V1, 300, SacConfig::default(), &mut rng, &mut |_, _| {});
        assert_eq!(
            data.episodes,
            collect_pendulum(&agent, PendulumVersion::V1, 3, true, &mut rng)
        );
        let mut second = ChaCha8Rng::seed_from_u64(7);
        second.set_stream(1);
        let by_mean = returns(&collect_pendulum(
            &agent,
            PendulumVersion::V1,
            MEAN_ACTION_EPISODES,
            false,
            &mut second,
        ));
        let mean = by_mean.iter().sum::<f64>() / 100.0;
        let var = by_mean.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / 99.0;
        assert!((data.mean_action_return.0 - mean).abs() < 1e-9);
        assert!((data.mean_action_return.1 - (var / 100.0).sqrt()).abs() < 1e-9);
        assert_ne!(data.mean_action_return.0, data.return_mean);
    }
}
