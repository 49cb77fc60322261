//! The baselines of the paper's §7.1, each on the MLE model of all trajectories: BasicRL,
//! RaMDP (Petrik et al., 2016), Robust MDP (Nilim & El Ghaoui, 2005; Iyengar, 2005), and
//! Pi_b-SPIBB / Pi_<=b-SPIBB (Laroche et al., 2019), with the reference code's stopping rules.

pub mod basic_rl;
pub mod ramdp;
pub mod robust_mdp;
pub mod spibb;

pub use basic_rl::{basic_rl, greedy_policy, policy_iteration};
pub use ramdp::ramdp;
pub use robust_mdp::robust_mdp;
pub use spibb::{spibb, spibb_leq};

/// The hyperparameter grids of the reference experiment.
pub const RAMDP_KAPPAS: [f64; 5] = [0.001, 0.003, 0.01, 0.1, 1.0];
pub const ROBUST_DELTAS: [f64; 5] = [0.001, 0.01, 0.1, 0.5, 1.0];
pub const SPIBB_N_WEDGES: [f64; 7] = [1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 20.0];
