//! Experiment drivers that reproduce the paper's figures, and speed benchmarks.

pub mod ablation;
pub mod alpha_density;
pub mod alpha_sweep;
pub mod alpha_sweep_continuous;
pub mod behaviour_data;
pub mod chaos;
pub mod compare;
pub mod continuous_protocol;
pub mod continuous_task;
pub mod critic_step;
pub mod kept_behaviour;
pub mod klac_step;
pub mod load;
#[cfg(feature = "mujoco")]
pub mod mujoco_data;
pub mod pendulum_data;
pub mod plot;
pub mod protocol_record;
pub mod queue;
pub mod random_mdp;
pub mod speed;
pub mod stop_signal;
pub mod yardsticks;
