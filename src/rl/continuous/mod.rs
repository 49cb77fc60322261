//! Continuous control (paper §6): networks and their training steps. So far: a fused MLP with
//! explicit forward and backward passes and Adam(W), the building block of every critic and
//! actor of §6.2 (see README's status table for what is still to come).

pub mod ac_bopah;
pub mod adam;
pub mod alpha;
pub mod behaviour_model;
pub mod checkpoint;
pub mod collect;
pub mod ensemble;
pub mod features;
pub mod hypergradient;
pub mod klac;
pub mod matmul;
pub mod mlp;
pub mod policy;
pub mod sac;
pub mod tanh_gaussian;
pub mod transitions;
pub mod vae;

/// A standard normal draw in f32 (every network and policy here samples its noise this way).
pub fn standard_normal(rng: &mut impl rand::Rng) -> f32 {
    let z: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng);
    z as f32
}
