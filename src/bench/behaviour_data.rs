//! Behaviour data files, for `bopah bench pendulum-data` and `bopah bench mujoco-data`: train
//! the SAC behaviour policy online in the environment, collect episodes with its stochastic
//! policy, and write them as upload-format JSON lines or as a D4RL-style `.npz`, reporting the
//! behaviour policy's return (of the logged episodes, and of its mean action), SAC's training
//! curve and the file's sha256.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::json;

use crate::data::continuous::parse_npz;
use crate::data::limits::DatasetLimits;
use crate::data::npz::{write_npz, NpyArray};
use sha2::{Digest, Sha256};

use crate::rl::continuous::behaviour_data::behaviour_episodes_in;
use crate::rl::continuous::collect::ContinuousStep;
use crate::rl::envs::environment::Environment;
use crate::store::files::hex;

/// What was written.
#[derive(Debug, Clone, Serialize)]
pub struct BehaviourDataReport {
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
    /// Of the written file.
    pub sha256: String,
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

/// Write `episodes` to `out` (`.npz`: D4RL's keys; otherwise upload-format JSON lines); the
/// file's sha256.
pub fn write_episodes(out: &Path, episodes: &[Vec<ContinuousStep>]) -> Result<String> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    if out.extension().is_some_and(|e| e == "npz") {
        write_d4rl_npz(out, episodes)?;
    } else {
        write_jsonl(out, episodes)?;
    }
    sha256_of(out)
}

/// The sha256 of a file, in hex.
pub fn sha256_of(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(hex(&Sha256::digest(&bytes)))
}

/// The episodes of a `.npz` that [`write_episodes`] wrote, as they were (the upload parser
/// reads it; every value was a float32, so none changes on the way).
pub fn read_npz_episodes(path: &Path) -> Result<Vec<Vec<ContinuousStep>>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let dataset = parse_npz(std::io::BufReader::new(file), &DatasetLimits::NONE)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    Ok(dataset
        .episodes
        .into_iter()
        .map(|e| {
            e.steps
                .into_iter()
                .map(|s| ContinuousStep {
                    state: s.state,
                    action: s.action,
                    reward: s.reward as f32,
                    next_state: s.next_state,
                    terminal: s.terminal,
                    timeout: s.timeout,
                })
                .collect()
        })
        .collect())
}

/// Train SAC for `behaviour_steps` in `env`, collect `episodes` of its stochastic policy and
/// write them to `out` (`.jsonl` or `.npz`).
pub fn write(
    env: &mut dyn Environment,
    behaviour_steps: usize,
    episodes: usize,
    seed: u64,
    out: &Path,
) -> Result<BehaviourDataReport> {
    let extension = out.extension().and_then(|e| e.to_str()).unwrap_or("");
    if extension != "jsonl" && extension != "npz" {
        bail!("--out must end in .jsonl or .npz, got {}", out.display());
    }
    let t = Instant::now();
    let data = behaviour_episodes_in(env, behaviour_steps, episodes, seed);
    let episodes = &data.episodes;
    let sha256 = write_episodes(out, episodes)?;
    Ok(BehaviourDataReport {
        out: out.to_path_buf(),
        episodes: episodes.len(),
        transitions: episodes.iter().map(Vec::len).sum(),
        behaviour_steps,
        behaviour_return_mean: data.return_mean,
        behaviour_return_std: data.return_std,
        behaviour_mean_action_return_mean: data.mean_action_return.0,
        behaviour_mean_action_return_std_error: data.mean_action_return.1,
        training_returns: data.training_returns.clone(),
        sha256,
        seconds: t.elapsed().as_secs_f64(),
    })
}
