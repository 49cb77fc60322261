//! Environments: the random MDPs of §7.1 (BOPAH and SPIBB protocols), the zeta-optimal
//! behaviour policy, and trajectory sampling; Pendulum (v0 and v1) for §7.2, and with the
//! `mujoco` feature Hopper, Walker2d and HalfCheetah for §7.2's MuJoCo tasks; the continuous ones behind
//! [`environment::Environment`].

pub mod environment;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod pendulum;
pub mod random_mdp;
