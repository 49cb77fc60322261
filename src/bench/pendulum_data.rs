//! `bopah bench pendulum-data`: train the SAC behaviour policy online on Pendulum, collect
//! episodes with its stochastic policy, and write them as upload-format JSON lines or as a
//! D4RL-style `.npz`, reporting the behaviour policy's return (of the logged episodes, and of
//! its mean action).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::json;

use crate::data::npz::{write_npz, NpyArray};
use crate::rl::continuous::collect::{collect_pendulum, ContinuousStep};
use crate::rl::continuous::sac::{train_on_pendulum, SacConfig};
use crate::rl::envs::pendulum::PendulumVersion;
use crate::rl::metrics::summarise;

/// Settings.
#[derive(Debug, Clone)]
pub struct PendulumData {
    pub version: PendulumVersion,
    pub episodes: usize,
    /// SAC training steps before collection (the behaviour "checkpoint").
    pub behaviour_steps: usize,
    pub seed: u64,
    pub out: PathBuf,
}

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct PendulumDataReport {
    pub out: PathBuf,
    pub episodes: usize,
    pub transitions: usize,
    pub behaviour_steps: usize,
    /// Undiscounted return of the collected episodes.
    pub behaviour_return_mean: f64,
    pub behaviour_return_std: f64,
    /// Return of the behaviour's mean action (mean and standard error over
    /// `MEAN_ACTION_EPISODES` episodes), the yardstick for policies evaluated by their mean.
    pub behaviour_mean_action_return_mean: f64,
    pub behaviour_mean_action_return_std_error: f64,
    /// Returns of SAC's training episodes (the learning curve up to the checkpoint).
    pub training_returns: Vec<f64>,
    pub seconds: f64,
}

fn write_jsonl(path: &Path, episodes: &[Vec<ContinuousStep>]) -> Result<()> {
    let mut w =
        std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    for (e, steps) in episodes.iter().enumerate() {
        for (t, s) in steps.iter().enumerate() {
            let row = json!({
                "episode": e, "step": t, "state": s.state, "action": s.action, "reward": s.reward,
                "next_state": s.next_state, "terminal": s.terminal, "timeout": s.timeout,
            });
            writeln!(w, "{row}")?;
        }
    }
    w.flush()?;
    Ok(())
}

fn write_d4rl_npz(path: &Path, episodes: &[Vec<ContinuousStep>]) -> Result<()> {
    let steps: Vec<&ContinuousStep> = episodes.iter().flatten().collect();
    let n = steps.len();
    let (od, ad) = (steps[0].state.len(), steps[0].action.len());
    let flat = |f: &dyn Fn(&ContinuousStep) -> &[f32]| steps.iter().flat_map(|s| f(s).to_vec()).collect::<Vec<f32>>();
    let arrays = [
        (
            "observations",
            NpyArray::F32 {
                shape: vec![n, od],
                data: flat(&|s| &s.state),
            },
        ),
        (
            "actions",
            NpyArray::F32 {
                shape: vec![n, ad],
                data: flat(&|s| &s.action),
            },
        ),
        (
            "rewards",
            NpyArray::F32 {
                shape: vec![n],
                data: steps.iter().map(|s| s.reward).collect(),
            },
        ),
        (
            "next_observations",
            NpyArray::F32 {
                shape: vec![n, od],
                data: flat(&|s| &s.next_state),
            },
        ),
        (
            "terminals",
            NpyArray::Bool {
                shape: vec![n],
                data: steps.iter().map(|s| s.terminal).collect(),
            },
        ),
        (
            "timeouts",
            NpyArray::Bool {
                shape: vec![n],
                data: steps.iter().map(|s| s.timeout).collect(),
            },
        ),
    ];
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    write_npz(std::io::BufWriter::new(file), &arrays)?;
    Ok(())
}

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

/// The behaviour data: SAC trained for `behaviour_steps`, then `episodes` episodes of its
/// stochastic policy, with their return, SAC's training-episode returns and the return of its
/// mean action.
pub fn behaviour_episodes(
    version: PendulumVersion,
    behaviour_steps: usize,
    episodes: usize,
    seed: u64,
) -> BehaviourData {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut training_returns = Vec::new();
    let agent = train_on_pendulum(version, behaviour_steps, SacConfig::default(), &mut rng, &mut |_, r| {
        training_returns.push(r)
    });
    let episodes = collect_pendulum(&agent, version, episodes, true, &mut rng);
    let (return_mean, return_std) = mean_and_std(&returns(&episodes));
    let mut mean_action_rng = ChaCha8Rng::seed_from_u64(seed);
    mean_action_rng.set_stream(1);
    let by_mean = returns(&collect_pendulum(
        &agent,
        version,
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

pub fn run(cfg: &PendulumData) -> Result<PendulumDataReport> {
    let extension = cfg.out.extension().and_then(|e| e.to_str()).unwrap_or("");
    if extension != "jsonl" && extension != "npz" {
        bail!("--out must end in .jsonl or .npz, got {}", cfg.out.display());
    }
    let t = Instant::now();
    let data = behaviour_episodes(cfg.version, cfg.behaviour_steps, cfg.episodes, cfg.seed);
    let episodes = &data.episodes;
    if let Some(dir) = cfg.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    if extension == "npz" {
        write_d4rl_npz(&cfg.out, episodes)?;
    } else {
        write_jsonl(&cfg.out, episodes)?;
    }
    Ok(PendulumDataReport {
        out: cfg.out.clone(),
        episodes: episodes.len(),
        transitions: episodes.iter().map(Vec::len).sum(),
        behaviour_steps: cfg.behaviour_steps,
        behaviour_return_mean: data.return_mean,
        behaviour_return_std: data.return_std,
        behaviour_mean_action_return_mean: data.mean_action_return.0,
        behaviour_mean_action_return_std_error: data.mean_action_return.1,
        training_returns: data.training_returns.clone(),
        seconds: t.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
