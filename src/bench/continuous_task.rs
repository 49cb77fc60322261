//! The environment a continuous benchmark ([`super::continuous_protocol`]) runs in: Pendulum
//! (the paper's Figure 2) or, with the `mujoco` feature, Hopper, Walker2d or HalfCheetah
//! (Figure 4). It gives the behaviour data (the project's SAC, then episodes of its stochastic
//! policy, seed 0 as the protocol fixes it) and the environment the runs are evaluated in.

#[cfg(feature = "mujoco")]
use std::path::PathBuf;

use anyhow::Result;

use crate::rl::continuous::behaviour_data::{behaviour_episodes, BehaviourData};
use crate::rl::envs::environment::Environment;
use crate::rl::envs::pendulum::PendulumVersion;

/// A continuous-control task.
#[derive(Debug, Clone)]
pub enum ContinuousTask {
    Pendulum(PendulumVersion),
    /// A MuJoCo task, its model file read from Gymnasium's `envs/mujoco/assets` folder.
    #[cfg(feature = "mujoco")]
    Mujoco {
        task: crate::rl::envs::mujoco::MujocoTask,
        assets: PathBuf,
    },
}

impl ContinuousTask {
    /// As Gymnasium spells it, lower case (`pendulum-v1`, `hopper-v4`).
    pub fn name(&self) -> &'static str {
        match self {
            ContinuousTask::Pendulum(PendulumVersion::V0) => "pendulum-v0",
            ContinuousTask::Pendulum(PendulumVersion::V1) => "pendulum-v1",
            #[cfg(feature = "mujoco")]
            ContinuousTask::Mujoco { task, .. } => task.as_str(),
        }
    }

    pub fn is_pendulum(&self) -> bool {
        matches!(self, ContinuousTask::Pendulum(_))
    }

    /// Every action coordinate lies in `[-max_action, max_action]`.
    pub fn max_action(&self) -> f64 {
        match self {
            ContinuousTask::Pendulum(_) => 2.0,
            #[cfg(feature = "mujoco")]
            ContinuousTask::Mujoco { .. } => 1.0,
        }
    }

    /// How many evaluations each run's learning curve averages over in the plot: the paper's
    /// Figure 4 (MuJoCo) draws a moving average of 20, its Figure 2 (Pendulum) the evaluations
    /// themselves.
    pub fn curve_window(&self) -> usize {
        if self.is_pendulum() {
            1
        } else {
            20
        }
    }

    /// The paper's settings that the service's job defaults no longer follow, under every run of
    /// a benchmark on this task (a benchmark's `--params` go over them): the authors' gradient
    /// penalty `lipschitz` (30; 100 on Walker2d) and the paper's valid critic
    /// (`valid_conservatism` 0). The benchmarks reproduce the paper, and their kept runs keep
    /// matching; the job defaults are the ones the evidence chose (docs/api.md).
    pub fn authors_settings(&self) -> serde_json::Value {
        use crate::data::continuous_params::AUTHORS_LIPSCHITZ;
        let lipschitz = match self {
            ContinuousTask::Pendulum(_) => AUTHORS_LIPSCHITZ,
            #[cfg(feature = "mujoco")]
            ContinuousTask::Mujoco { task, .. } => {
                use crate::rl::envs::mujoco::MujocoTask;
                if matches!(task, MujocoTask::Walker2dV4 | MujocoTask::Walker2dV5) {
                    100.0
                } else {
                    AUTHORS_LIPSCHITZ
                }
            }
        };
        serde_json::json!({"lipschitz": lipschitz, "valid_conservatism": 0.0})
    }

    /// The job parameter `environment` (only Pendulum's: a job evaluates in it by itself).
    pub fn job_environment(&self) -> Option<&'static str> {
        self.is_pendulum().then(|| self.name())
    }

    /// An environment to evaluate the runs in, for a task that the job parameters cannot name.
    pub fn evaluation_environment(&self) -> Result<Option<Box<dyn Environment>>> {
        match self {
            ContinuousTask::Pendulum(_) => Ok(None),
            #[cfg(feature = "mujoco")]
            ContinuousTask::Mujoco { task, assets } => {
                Ok(Some(Box::new(super::mujoco_data::environment(*task, assets)?)))
            }
        }
    }

    /// SAC trained online for `behaviour_steps`, then `episodes` episodes of its stochastic
    /// policy (seed 0).
    pub fn behaviour(&self, behaviour_steps: usize, episodes: usize) -> Result<BehaviourData> {
        match self {
            ContinuousTask::Pendulum(version) => Ok(behaviour_episodes(*version, behaviour_steps, episodes, 0)),
            #[cfg(feature = "mujoco")]
            ContinuousTask::Mujoco { task, assets } => {
                let mut env = super::mujoco_data::environment(*task, assets)?;
                Ok(crate::rl::continuous::behaviour_data::behaviour_episodes_in(
                    &mut env,
                    behaviour_steps,
                    episodes,
                    0,
                ))
            }
        }
    }
}
