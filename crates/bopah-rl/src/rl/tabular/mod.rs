//! Tabular (model-based) BOPAH: exact evaluation, the MLE model, KL-regularised policy
//! iteration (§4.1), the exact hypergradient (Theorem 5.1), BOPAH itself (§5) and the baselines
//! of §7.1.

pub mod algorithm;
pub mod alpha;
pub mod baselines;
pub mod behaviour;
pub mod bopah;
pub mod evaluation;
pub mod hypergradient;
pub mod kl_policy_iteration;
pub mod mdp;
pub mod model;
pub mod policy;

pub use alpha::AlphaParameterisation;
pub use behaviour::BehaviourPolicy;
pub use bopah::{bopah, BopahConfig, BopahResult, Profile, TabularProblem};
pub use evaluation::{evaluate, rho};
pub use hypergradient::{hypergradient, hypergradient_forward, Hypergradient};
pub use kl_policy_iteration::{kl_regularised_policy_iteration, KlRegularisedSolution};
pub use mdp::FiniteMdp;
pub use model::{Trajectory, Transition, TransitionCounts, UnseenPairs};
pub use policy::{ActMode, TabularPolicy};
