//! Environments: the random MDPs of §7.1 (BOPAH and SPIBB protocols), the zeta-optimal
//! behaviour policy, and trajectory sampling.

pub mod random_mdp;
