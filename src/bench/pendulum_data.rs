//! `bopah bench pendulum-data`: Pendulum's behaviour data (see [`super::behaviour_data`]).

use std::path::PathBuf;

use anyhow::Result;

use super::behaviour_data::{write, BehaviourDataReport};
use crate::rl::envs::pendulum::{Pendulum, PendulumVersion};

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

pub fn run(cfg: &PendulumData) -> Result<BehaviourDataReport> {
    let mut env = Pendulum::at(cfg.version, 0.0, 0.0);
    write(&mut env, cfg.behaviour_steps, cfg.episodes, cfg.seed, &cfg.out)
}
