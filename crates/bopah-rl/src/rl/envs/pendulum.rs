//! Pendulum swing-up (the paper's §7.2 / Figure 2 task), natively, in both versions:
//! * [`PendulumVersion::V1`], gymnasium's current `Pendulum-v1`: the velocity is clipped first
//!   and the angle integrates the clipped velocity;
//! * [`PendulumVersion::V0`], gym 0.17's `Pendulum-v0` (the paper's): the angle integrates the
//!   unclipped velocity, written as `-15 sin(th + pi)`.
//!
//! Constants: max speed 8, max torque 2, dt 0.05, g 10, m 1, l 1. The reward
//! `-(angle_normalize(th)^2 + 0.1 thdot^2 + 0.001 u^2)` is computed from the state before the
//! step. Observation `[cos th, sin th, thdot]`; start `th ~ U(-pi, pi)`, `thdot ~ U(-1, 1)`;
//! 200 steps then a timeout (never terminal). All in f64.

use rand::Rng;

pub const MAX_SPEED: f64 = 8.0;
pub const MAX_TORQUE: f64 = 2.0;
pub const DT: f64 = 0.05;
pub const G: f64 = 10.0;
pub const MASS: f64 = 1.0;
pub const LENGTH: f64 = 1.0;
/// Steps before the time limit.
pub const HORIZON: usize = 200;

/// Which dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PendulumVersion {
    V0,
    V1,
}

impl std::str::FromStr for PendulumVersion {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "pendulum-v0" => Ok(PendulumVersion::V0),
            "pendulum-v1" => Ok(PendulumVersion::V1),
            other => Err(format!(
                "unknown environment '{other}' (expected pendulum-v1 or pendulum-v0)"
            )),
        }
    }
}

/// `((x + pi) mod 2 pi) - pi`, with the floored modulo of Python.
pub fn angle_normalize(x: f64) -> f64 {
    (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// One step's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PendulumStep {
    pub observation: [f64; 3],
    pub reward: f64,
    /// Never true: Pendulum has no terminal state.
    pub terminal: bool,
    /// The 200-step time limit was reached.
    pub timeout: bool,
}

/// The pendulum's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pendulum {
    pub version: PendulumVersion,
    pub theta: f64,
    pub theta_dot: f64,
    pub steps: usize,
}

impl Pendulum {
    /// A pendulum at a given state.
    pub fn at(version: PendulumVersion, theta: f64, theta_dot: f64) -> Pendulum {
        Pendulum {
            version,
            theta,
            theta_dot,
            steps: 0,
        }
    }

    /// The start distribution.
    pub fn reset(version: PendulumVersion, rng: &mut impl Rng) -> Pendulum {
        let theta = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
        let theta_dot = rng.gen_range(-1.0..1.0);
        Pendulum::at(version, theta, theta_dot)
    }

    pub fn observation(&self) -> [f64; 3] {
        [self.theta.cos(), self.theta.sin(), self.theta_dot]
    }

    /// Apply torque `u` (clipped to [-2, 2]).
    pub fn step(&mut self, u: f64) -> PendulumStep {
        let u = u.clamp(-MAX_TORQUE, MAX_TORQUE);
        let (th, thdot) = (self.theta, self.theta_dot);
        let reward = -(angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u);
        let gravity = 3.0 * G / (2.0 * LENGTH);
        let torque = 3.0 / (MASS * LENGTH * LENGTH);
        match self.version {
            PendulumVersion::V1 => {
                let w = (thdot + (gravity * th.sin() + torque * u) * DT).clamp(-MAX_SPEED, MAX_SPEED);
                self.theta = th + w * DT;
                self.theta_dot = w;
            }
            PendulumVersion::V0 => {
                let w = thdot + (-gravity * (th + std::f64::consts::PI).sin() + torque * u) * DT;
                self.theta = th + w * DT;
                self.theta_dot = w.clamp(-MAX_SPEED, MAX_SPEED);
            }
        }
        self.steps += 1;
        PendulumStep {
            observation: self.observation(),
            reward,
            terminal: false,
            timeout: self.steps >= HORIZON,
        }
    }
}

impl super::environment::Environment for Pendulum {
    fn observation_dim(&self) -> usize {
        3
    }

    fn action_dim(&self) -> usize {
        1
    }

    fn horizon(&self) -> usize {
        HORIZON
    }

    fn max_action(&self) -> f64 {
        MAX_TORQUE
    }

    fn reset(&mut self, mut rng: &mut dyn rand::RngCore) -> Vec<f64> {
        *self = Pendulum::reset(self.version, &mut rng);
        self.observation().to_vec()
    }

    fn step(&mut self, action: &[f64]) -> super::environment::EnvStep {
        let step = Pendulum::step(self, action[0]);
        super::environment::EnvStep {
            observation: step.observation.to_vec(),
            reward: step.reward,
            terminal: step.terminal,
            timeout: step.timeout,
        }
    }
}
