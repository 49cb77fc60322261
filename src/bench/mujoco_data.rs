//! `bopah bench mujoco-data`: the behaviour data of a MuJoCo task (Hopper, Walker2d or
//! HalfCheetah, -v4; see [`super::behaviour_data`]), in the shapes of `bench pendulum-data`:
//! `state` is Gymnasium's observation, `action` in the environment's units, `terminal` an
//! unhealthy end and `timeout` the 1,000-step limit. The model file is read from the installed
//! `gymnasium` package: `--mujoco-assets` or `BOPAH_MUJOCO_ASSETS` names its
//! `envs/mujoco/assets` folder (`scripts/mujoco.sh` sets it).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::behaviour_data::{write, BehaviourDataReport};
use crate::rl::envs::mujoco::{MujocoEnv, MujocoTask};

/// Settings.
#[derive(Debug, Clone)]
pub struct MujocoData {
    pub task: MujocoTask,
    /// Gymnasium's `envs/mujoco/assets` folder.
    pub assets: PathBuf,
    pub episodes: usize,
    /// SAC training steps before collection (the paper: half a million).
    pub behaviour_steps: usize,
    pub seed: u64,
    pub out: PathBuf,
}

/// The task's environment, on the model file in Gymnasium's `assets` folder.
pub fn environment(task: MujocoTask, assets: &Path) -> Result<MujocoEnv> {
    let path = assets.join(task.rules().model_file);
    let xml = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "reading {} (is --mujoco-assets Gymnasium's envs/mujoco/assets?)",
            path.display()
        )
    })?;
    Ok(MujocoEnv::new(task, &xml)?)
}

pub fn run(cfg: &MujocoData) -> Result<BehaviourDataReport> {
    let mut env = environment(cfg.task, &cfg.assets)?;
    write(&mut env, cfg.behaviour_steps, cfg.episodes, cfg.seed, &cfg.out)
}
