//! Gymnasium's rules for the three MuJoCo tasks of the paper's §7.2, as `gymnasium` 1.4.0 writes
//! them for the -v4 versions (whose model files and rewards are those of the paper's -v2):
//!
//! | | Hopper-v4 | Walker2d-v4 | HalfCheetah-v4 |
//! |---|---|---|---|
//! | model file | `hopper.xml` | `walker2d.xml` | `half_cheetah.xml` |
//! | frame skip | 4 | 4 | 5 |
//! | reward | `x_vel + 1 - 1e-3 |a|^2` | `x_vel + 1 - 1e-3 |a|^2` | `x_vel - 0.1 |a|^2` |
//! | healthy (else terminal) | `qpos[1] > 0.7`, `|qpos[2]| < 0.2`, `|state[2:]| < 100` | `0.8 < qpos[1] < 2`, `|qpos[2]| < 1` | always |
//! | observation | `qpos[1:]`, `clip(qvel, ±10)` | `qpos[1:]`, `clip(qvel, ±10)` | `qpos[1:]`, `qvel` |
//! | reset noise | `qpos, qvel += U(±5e-3)` | `qpos, qvel += U(±5e-3)` | `qpos += U(±0.1)`, `qvel += 0.1 N(0, 1)` |
//!
//! `x_vel` is the change of `qpos[0]` over one environment step divided by `dt = timestep x frame
//! skip`, `state` is `(qpos, qvel)`, and the bounds are strict. Episodes time out after 1,000
//! steps. The healthy reward is paid on every step, the terminal one included (v4's
//! `terminate_when_unhealthy`).
//!
//! The -v5 versions, an option, change two things: the healthy reward is paid only while
//! healthy (so not on the terminal step), and Walker2d-v5 has its own model file
//! (`walker2d_v5.xml`: the same friction under both feet). HalfCheetah-v5 computes what v4 does.

/// Which task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MujocoTask {
    HopperV4,
    Walker2dV4,
    HalfCheetahV4,
    HopperV5,
    Walker2dV5,
    HalfCheetahV5,
}

/// How the reset perturbs the initial velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VelocityNoise {
    /// `U(-scale, scale)` per coordinate.
    Uniform,
    /// `scale x N(0, 1)` per coordinate.
    Normal,
}

/// When a state is healthy (every bound strict).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthyRanges {
    /// Height `qpos[1]`.
    pub z: (f64, f64),
    /// Torso angle `qpos[2]`.
    pub angle: (f64, f64),
    /// Every coordinate of `(qpos, qvel)[2:]`, where checked.
    pub state: Option<(f64, f64)>,
}

/// One task's constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskRules {
    pub model_file: &'static str,
    pub frame_skip: usize,
    pub forward_reward_weight: f64,
    pub ctrl_cost_weight: f64,
    /// Paid every step, with termination when unhealthy; `None`: never terminal.
    pub healthy: Option<(f64, HealthyRanges)>,
    /// The healthy reward is paid on the terminal (unhealthy) step too (v4), or only while
    /// healthy (v5).
    pub healthy_reward_when_unhealthy: bool,
    /// Observed velocities are clipped to `[-c, c]`.
    pub velocity_clip: Option<f64>,
    pub reset_noise_scale: f64,
    pub velocity_noise: VelocityNoise,
}

/// Steps before Gymnasium's time limit, for all three.
pub const HORIZON: usize = 1000;

impl MujocoTask {
    pub const ALL: [MujocoTask; 6] = [
        MujocoTask::HopperV4,
        MujocoTask::Walker2dV4,
        MujocoTask::HalfCheetahV4,
        MujocoTask::HopperV5,
        MujocoTask::Walker2dV5,
        MujocoTask::HalfCheetahV5,
    ];

    /// The name `gymnasium.make` takes.
    pub fn gymnasium_id(self) -> &'static str {
        match self {
            MujocoTask::HopperV4 => "Hopper-v4",
            MujocoTask::Walker2dV4 => "Walker2d-v4",
            MujocoTask::HalfCheetahV4 => "HalfCheetah-v4",
            MujocoTask::HopperV5 => "Hopper-v5",
            MujocoTask::Walker2dV5 => "Walker2d-v5",
            MujocoTask::HalfCheetahV5 => "HalfCheetah-v5",
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            MujocoTask::HopperV4 => "hopper-v4",
            MujocoTask::Walker2dV4 => "walker2d-v4",
            MujocoTask::HalfCheetahV4 => "halfcheetah-v4",
            MujocoTask::HopperV5 => "hopper-v5",
            MujocoTask::Walker2dV5 => "walker2d-v5",
            MujocoTask::HalfCheetahV5 => "halfcheetah-v5",
        }
    }

    pub fn rules(self) -> TaskRules {
        let walking = |z, angle, state| TaskRules {
            model_file: "",
            frame_skip: 4,
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 1e-3,
            healthy: Some((1.0, HealthyRanges { z, angle, state })),
            healthy_reward_when_unhealthy: true,
            velocity_clip: Some(10.0),
            reset_noise_scale: 5e-3,
            velocity_noise: VelocityNoise::Uniform,
        };
        let hopper = TaskRules {
            model_file: "hopper.xml",
            ..walking((0.7, f64::INFINITY), (-0.2, 0.2), Some((-100.0, 100.0)))
        };
        let walker = walking((0.8, 2.0), (-1.0, 1.0), None);
        match self {
            MujocoTask::HopperV4 => hopper,
            MujocoTask::HopperV5 => TaskRules {
                healthy_reward_when_unhealthy: false,
                ..hopper
            },
            MujocoTask::Walker2dV4 => TaskRules {
                model_file: "walker2d.xml",
                ..walker
            },
            MujocoTask::Walker2dV5 => TaskRules {
                model_file: "walker2d_v5.xml",
                healthy_reward_when_unhealthy: false,
                ..walker
            },
            MujocoTask::HalfCheetahV4 | MujocoTask::HalfCheetahV5 => TaskRules {
                model_file: "half_cheetah.xml",
                frame_skip: 5,
                forward_reward_weight: 1.0,
                ctrl_cost_weight: 0.1,
                healthy: None,
                healthy_reward_when_unhealthy: false,
                velocity_clip: None,
                reset_noise_scale: 0.1,
                velocity_noise: VelocityNoise::Normal,
            },
        }
    }
}

impl std::str::FromStr for MujocoTask {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        MujocoTask::ALL.into_iter().find(|t| t.as_str() == s).ok_or_else(|| {
            format!("unknown MuJoCo task '{s}' (expected hopper-v4, walker2d-v4 or halfcheetah-v4, or their -v5)")
        })
    }
}

impl HealthyRanges {
    /// Gymnasium's `is_healthy` for `qpos`, `qvel`.
    pub fn is_healthy(&self, qpos: &[f64], qvel: &[f64]) -> bool {
        let inside = |x: f64, (low, high): (f64, f64)| low < x && x < high;
        let state_ok = self
            .state
            .is_none_or(|range| qpos.iter().chain(qvel).skip(2).all(|&x| inside(x, range)));
        state_ok && inside(qpos[1], self.z) && inside(qpos[2], self.angle)
    }
}
