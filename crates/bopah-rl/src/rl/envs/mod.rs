//! Environments: the random MDPs of §7.1 (BOPAH and SPIBB protocols), the zeta-optimal
//! behaviour policy, and trajectory sampling; Pendulum (v0 and v1) for §7.2.

pub mod pendulum;
pub mod random_mdp;
