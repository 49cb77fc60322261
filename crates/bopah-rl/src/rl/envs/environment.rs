//! The environment trait that the continuous benchmarks roll policies out in: Pendulum (§7.2,
//! Figure 2) and, with the `mujoco` feature, Hopper, Walker2d and HalfCheetah (§7.2, Figure 4).
//! Observations and actions are `f64` vectors in the environment's own units; an episode ends
//! with `terminal` (an absorbing state: no bootstrap) or `timeout` (the time limit: bootstrap).

use rand::RngCore;

/// One step's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvStep {
    pub observation: Vec<f64>,
    pub reward: f64,
    /// The episode reached an absorbing state (an unhealthy robot).
    pub terminal: bool,
    /// The time limit was reached.
    pub timeout: bool,
}

/// A continuous-control environment.
pub trait Environment {
    fn observation_dim(&self) -> usize;
    fn action_dim(&self) -> usize;
    /// Steps before the time limit.
    fn horizon(&self) -> usize;
    /// Every action coordinate lies in `[-max_action, max_action]` (policies act in (-1, 1) and
    /// are scaled by it).
    fn max_action(&self) -> f64;
    /// A start state drawn from the environment's reset distribution; its observation.
    fn reset(&mut self, rng: &mut dyn RngCore) -> Vec<f64>;
    /// Apply `action` (length [`Environment::action_dim`]).
    fn step(&mut self, action: &[f64]) -> EnvStep;
}
