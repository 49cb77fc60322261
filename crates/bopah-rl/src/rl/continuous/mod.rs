//! Continuous control (paper §6): the networks, trainers and estimators of AC-BOPAH and its
//! baselines. A fused MLP with explicit forward and backward passes and Adam(W) is the building
//! block of every critic and actor; `ac_bopah` is the trainer (eq. 14-16 critics, the actor of
//! `klac`, the hypergradient of `hypergradient`, alpha of `alpha` over `features`), KLAC its
//! fixed-alpha case; `behaviour_model` is BC, `vae` VAE-BC, `bcq` and `bear` the
//! support-constrained baselines (on the critics of `q_critics`), `sac` the online behaviour policy;
//! `policy` is what is served and `checkpoint` what is saved; `validation_probe` reads the
//! validation signal at the end of a run, `penalty_binding` how hard the critics' gradient
//! penalty binds; `subnormals` flushes subnormal
//! floats to zero while a job trains.

pub mod ac_bopah;
pub mod alpha;
pub mod bcq;
pub mod bear;
pub mod behaviour_data;
pub mod behaviour_model;
pub mod checkpoint;
pub mod collect;
pub mod critic_values;
pub mod ensemble;
pub mod features;
pub mod hypergradient;
pub mod klac;
pub mod matmul;
pub mod mlp;
pub mod penalty_binding;
pub mod policy;
pub mod q_critics;
pub mod sac;
pub mod subnormals;
pub mod tanh_gaussian;
pub mod transitions;
pub mod vae;
pub mod validation_probe;

/// A standard normal draw in f32 (every network and policy here samples its noise this way).
pub fn standard_normal(rng: &mut impl rand::Rng) -> f32 {
    let z: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng);
    z as f32
}

/// Rows `[obs, act]` of a batch (`od` and `ad` numbers each), into `out` (cleared first).
pub fn concat_rows(out: &mut Vec<f32>, obs: &[f32], od: usize, act: &[f32], ad: usize) {
    out.clear();
    for (o, a) in obs.chunks(od).zip(act.chunks(ad)) {
        out.extend_from_slice(o);
        out.extend_from_slice(a);
    }
}
