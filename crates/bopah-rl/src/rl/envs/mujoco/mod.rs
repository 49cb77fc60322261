//! Hopper, Walker2d and HalfCheetah (the paper's §7.2 MuJoCo tasks) stepped by MuJoCo itself,
//! through the `mujoco-rs` bindings, under Gymnasium's rules ([`tasks`]). A step is what
//! Gymnasium's `MujocoEnv.do_simulation` does: write the action to `ctrl`, `mj_step` frame-skip
//! times, then `mj_rnePostConstraint`. A reset is `mj_resetData`, the task's reset noise on the
//! default pose (`qpos0`, zero velocity), and `mj_forward`.
//!
//! The model is compiled from the XML text of Gymnasium's own model file: the caller reads it
//! (from the installed `gymnasium` package), so that nothing here touches the file system.

pub mod tasks;

use mujoco_rs::prelude::{MjData, MjModel};
use rand::RngCore;
use rand_distr::{Distribution, StandardNormal, Uniform};

pub use tasks::{MujocoTask, TaskRules, VelocityNoise, HORIZON};

use super::environment::{EnvStep, Environment};

/// The model text could not be compiled.
#[derive(Debug, thiserror::Error)]
#[error("MuJoCo could not compile the model of {task}: {reason}")]
pub struct ModelError {
    pub task: &'static str,
    pub reason: String,
}

/// A MuJoCo task under Gymnasium's rules.
pub struct MujocoEnv {
    task: MujocoTask,
    rules: TaskRules,
    data: MjData<Box<MjModel>>,
    /// `qpos0`: Gymnasium's `init_qpos`.
    init_qpos: Vec<f64>,
    /// The length of one environment step (`timestep x frame_skip`).
    dt: f64,
    /// The largest |bound| of the actuators' control ranges (1 for all three tasks).
    max_action: f64,
    steps: usize,
}

impl MujocoEnv {
    /// `task` on the model compiled from `model_xml` (the text of its Gymnasium model file).
    pub fn new(task: MujocoTask, model_xml: &str) -> Result<MujocoEnv, ModelError> {
        let rules = task.rules();
        let model = MjModel::from_xml_string(model_xml).map_err(|e| ModelError {
            task: task.as_str(),
            reason: e.to_string(),
        })?;
        let dt = model.opt().timestep * rules.frame_skip as f64;
        let init_qpos = model.qpos0().to_vec();
        let max_action = model
            .actuator_ctrlrange()
            .iter()
            .flat_map(|range| range.iter().map(|b| b.abs()))
            .fold(0.0, f64::max);
        let mut data = MjData::new(Box::new(model));
        data.forward();
        Ok(MujocoEnv {
            task,
            rules,
            data,
            init_qpos,
            dt,
            max_action,
            steps: 0,
        })
    }

    pub fn task(&self) -> MujocoTask {
        self.task
    }

    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Gymnasium's `set_state`: the simulation reset (`mj_resetData`), these positions and
    /// velocities, `mj_forward`; the step count starts again. Its observation.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Vec<f64> {
        assert_eq!(qpos.len(), self.data.qpos().len(), "qpos length");
        assert_eq!(qvel.len(), self.data.qvel().len(), "qvel length");
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.steps = 0;
        self.observation()
    }

    /// A start state of the task's reset distribution (not a copy of NumPy's draws: the same
    /// rule on this crate's generator).
    pub fn start_state(&self, rng: &mut dyn RngCore) -> (Vec<f64>, Vec<f64>) {
        let scale = self.rules.reset_noise_scale;
        let uniform = Uniform::new(-scale, scale);
        let qpos = self.init_qpos.iter().map(|&q| q + uniform.sample(rng)).collect();
        let nv = self.data.qvel().len();
        let qvel = (0..nv)
            .map(|_| match self.rules.velocity_noise {
                VelocityNoise::Uniform => uniform.sample(rng),
                VelocityNoise::Normal => {
                    let z: f64 = StandardNormal.sample(rng);
                    scale * z
                }
            })
            .collect();
        (qpos, qvel)
    }

    /// Gymnasium's `_get_obs`: positions without the first (the forward position), then the
    /// velocities, clipped where the task says so.
    pub fn observation(&self) -> Vec<f64> {
        let clip = self.rules.velocity_clip;
        let velocities = self.data.qvel().iter().map(|&v| clip.map_or(v, |c| v.clamp(-c, c)));
        self.data.qpos()[1..].iter().copied().chain(velocities).collect()
    }

    fn is_healthy(&self) -> bool {
        self.rules
            .healthy
            .is_none_or(|(_, ranges)| ranges.is_healthy(self.data.qpos(), self.data.qvel()))
    }
}

impl Environment for MujocoEnv {
    fn observation_dim(&self) -> usize {
        self.data.qpos().len() - 1 + self.data.qvel().len()
    }

    fn action_dim(&self) -> usize {
        self.data.ctrl().len()
    }

    fn horizon(&self) -> usize {
        HORIZON
    }

    fn max_action(&self) -> f64 {
        self.max_action
    }

    fn reset(&mut self, rng: &mut dyn RngCore) -> Vec<f64> {
        let (qpos, qvel) = self.start_state(rng);
        self.set_state(&qpos, &qvel)
    }

    fn step(&mut self, action: &[f64]) -> EnvStep {
        assert_eq!(action.len(), self.action_dim(), "action length");
        let x_before = self.data.qpos()[0];
        self.data.ctrl_mut().copy_from_slice(action);
        for _ in 0..self.rules.frame_skip {
            self.data.step();
        }
        self.data.rne_post_constraint();
        let x_velocity = (self.data.qpos()[0] - x_before) / self.dt;
        // NumPy's `np.sum(np.square(action))`, in order.
        let ctrl_cost = self.rules.ctrl_cost_weight * action.iter().fold(0.0, |sum, a| sum + a * a);
        let forward_reward = self.rules.forward_reward_weight * x_velocity;
        let (reward, terminal) = match self.rules.healthy {
            Some((healthy_reward, _)) => {
                let healthy = self.is_healthy();
                let paid = if healthy || self.rules.healthy_reward_when_unhealthy {
                    healthy_reward
                } else {
                    0.0
                };
                ((forward_reward + paid) - ctrl_cost, !healthy)
            }
            None => (forward_reward - ctrl_cost, false),
        };
        self.steps += 1;
        EnvStep {
            observation: self.observation(),
            reward,
            terminal,
            timeout: self.steps >= HORIZON,
        }
    }
}
