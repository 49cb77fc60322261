//! `bopah bench pendulum-data`: train the SAC behaviour policy online on Pendulum, collect
//! episodes with its stochastic policy, and write them as upload-format JSON lines or as a
//! D4RL-style `.npz`, reporting the behaviour policy's return.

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

/// The behaviour data: SAC trained for `behaviour_steps`, then `episodes` episodes of its
/// stochastic policy; with the episodes' mean and std of undiscounted return and SAC's
/// training-episode returns.
pub fn behaviour_episodes(
    version: PendulumVersion,
    behaviour_steps: usize,
    episodes: usize,
    seed: u64,
) -> (Vec<Vec<ContinuousStep>>, f64, f64, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut training_returns = Vec::new();
    let agent = train_on_pendulum(version, behaviour_steps, SacConfig::default(), &mut rng, &mut |_, r| {
        training_returns.push(r)
    });
    let episodes = collect_pendulum(&agent, version, episodes, &mut rng);
    let returns: Vec<f64> = episodes
        .iter()
        .map(|e| e.iter().map(|s| f64::from(s.reward)).sum())
        .collect();
    let mean = returns.iter().sum::<f64>() / returns.len() as f64;
    let std = (returns.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / returns.len() as f64).sqrt();
    (episodes, mean, std, training_returns)
}

pub fn run(cfg: &PendulumData) -> Result<PendulumDataReport> {
    let extension = cfg.out.extension().and_then(|e| e.to_str()).unwrap_or("");
    if extension != "jsonl" && extension != "npz" {
        bail!("--out must end in .jsonl or .npz, got {}", cfg.out.display());
    }
    let t = Instant::now();
    let (episodes, mean, std, training_returns) =
        behaviour_episodes(cfg.version, cfg.behaviour_steps, cfg.episodes, cfg.seed);
    if let Some(dir) = cfg.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    if extension == "npz" {
        write_d4rl_npz(&cfg.out, &episodes)?;
    } else {
        write_jsonl(&cfg.out, &episodes)?;
    }
    Ok(PendulumDataReport {
        out: cfg.out.clone(),
        episodes: episodes.len(),
        transitions: episodes.iter().map(Vec::len).sum(),
        behaviour_steps: cfg.behaviour_steps,
        behaviour_return_mean: mean,
        behaviour_return_std: std,
        training_returns,
        seconds: t.elapsed().as_secs_f64(),
    })
}
