//! Checkpoints of the continuous trainers: every parameter vector, target network and Adam
//! moment as a named f32 tensor in a safetensors file, and the counters (Adam steps, trainer
//! steps) plus whatever non-tensor state the caller adds (alpha, RNG positions, curves) as the
//! file's string metadata. Restoring one and training on gives bit for bit what an
//! uninterrupted run gives.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use super::ac_bopah::{AcBopah, Critic, ValueNet};
use super::bcq::Bcq;
use super::bear::Bear;
use super::behaviour_model::BehaviourModel;
use super::ensemble::Ensemble;
use super::mlp::Mlp;
use super::q_critics::QCritics;
use super::vae::VaeBc;
use crate::rl::adam::Adam;

/// A checkpoint that does not fit the trainer it is restored into.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a safetensors file: {0}")]
    Format(String),
    #[error("tensor {0} is missing")]
    Missing(String),
    #[error("tensor {name} has {found} values, expected {expected}")]
    Shape {
        name: String,
        found: usize,
        expected: usize,
    },
    #[error("metadata {0} is missing or malformed")]
    Metadata(String),
}

/// Mutable views of a trainer's state, by name.
#[derive(Default)]
pub struct StateViews<'a> {
    pub tensors: Vec<(String, &'a mut Vec<f32>)>,
    pub counters: Vec<(String, &'a mut u64)>,
}

/// Something with checkpointable state.
pub trait Checkpointed {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>);
}

impl Checkpointed for Mlp {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        out.tensors.push((format!("{prefix}.params"), &mut self.params));
    }
}

impl Checkpointed for Adam<f32> {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        out.tensors.push((format!("{prefix}.m"), &mut self.m));
        out.tensors.push((format!("{prefix}.v"), &mut self.v));
        out.counters.push((format!("{prefix}.step"), &mut self.step));
    }
}

impl Checkpointed for Ensemble {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        for (k, (head, opt)) in self.heads.iter_mut().zip(self.opts.iter_mut()).enumerate() {
            head.views(&format!("{prefix}.head{k}"), out);
            opt.views(&format!("{prefix}.head{k}.adam"), out);
        }
    }
}

impl Checkpointed for BehaviourModel {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.net.views(prefix, out);
        self.opt.views(&format!("{prefix}.adam"), out);
    }
}

impl Checkpointed for VaeBc {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.encoder.views(&format!("{prefix}.encoder"), out);
        self.encoder_opt.views(&format!("{prefix}.encoder.adam"), out);
        self.decoder.views(&format!("{prefix}.decoder"), out);
        self.decoder_opt.views(&format!("{prefix}.decoder.adam"), out);
    }
}

impl Checkpointed for ValueNet {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.net.views(prefix, out);
        self.target.views(&format!("{prefix}.target"), out);
        self.opt.views(&format!("{prefix}.adam"), out);
    }
}

impl Checkpointed for Critic {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.q.views(&format!("{prefix}.q"), out);
        self.v.views(&format!("{prefix}.v"), out);
    }
}

impl Checkpointed for AcBopah {
    /// The networks and optimisers; `alpha` and its ascent are f64 and go in the metadata.
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.actor.views(&format!("{prefix}actor"), out);
        self.actor_opt.views(&format!("{prefix}actor.adam"), out);
        self.behaviour.views(&format!("{prefix}behaviour"), out);
        self.reward.views(&format!("{prefix}reward"), out);
        self.kl.views(&format!("{prefix}kl"), out);
        self.valid.views(&format!("{prefix}valid"), out);
        out.counters.push((format!("{prefix}steps"), &mut self.steps));
    }
}

impl Checkpointed for QCritics {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.q.views(prefix, out);
        for (k, t) in self.targets.iter_mut().enumerate() {
            t.views(&format!("{prefix}.target{k}"), out);
        }
    }
}

impl Checkpointed for Bcq {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.vae.views(&format!("{prefix}vae"), out);
        self.perturbation.views(&format!("{prefix}perturbation"), out);
        self.perturbation_target
            .views(&format!("{prefix}perturbation.target"), out);
        self.perturbation_opt.views(&format!("{prefix}perturbation.adam"), out);
        self.critics.views(&format!("{prefix}critics"), out);
    }
}

impl Checkpointed for Bear {
    fn views<'a>(&'a mut self, prefix: &str, out: &mut StateViews<'a>) {
        self.actor.views(&format!("{prefix}actor"), out);
        self.actor_target.views(&format!("{prefix}actor.target"), out);
        self.actor_opt.views(&format!("{prefix}actor.adam"), out);
        self.vae.views(&format!("{prefix}vae"), out);
        self.critics.views(&format!("{prefix}critics"), out);
        out.tensors
            .push((format!("{prefix}log_lagrange"), &mut self.log_lagrange));
        self.lagrange_opt.views(&format!("{prefix}log_lagrange.adam"), out);
        out.counters.push((format!("{prefix}steps"), &mut self.steps));
    }
}

/// Serialise `state`'s tensors and counters with extra metadata.
pub fn save(state: &mut dyn Checkpointed, mut metadata: HashMap<String, String>) -> Result<Vec<u8>, CheckpointError> {
    let mut views = StateViews::default();
    state.views("", &mut views);
    let bytes: Vec<(String, Vec<u8>)> = views
        .tensors
        .iter()
        .map(|(n, v)| (n.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    for (n, c) in &views.counters {
        metadata.insert(format!("counter.{n}"), c.to_string());
    }
    let tensors = bytes
        .iter()
        .map(|(n, b)| Ok((n.clone(), TensorView::new(Dtype::F32, vec![b.len() / 4], b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| CheckpointError::Format(e.to_string()))?;
    safetensors::serialize(tensors, Some(metadata)).map_err(|e| CheckpointError::Format(e.to_string()))
}

/// Restore `state` from `bytes` (every tensor and counter must be there with its exact size);
/// returns the metadata. `state` is unchanged on error.
pub fn restore(state: &mut dyn Checkpointed, bytes: &[u8]) -> Result<HashMap<String, String>, CheckpointError> {
    let file = SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Format(e.to_string()))?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| CheckpointError::Format(e.to_string()))?;
    let metadata = header.metadata().clone().unwrap_or_default();
    let mut views = StateViews::default();
    state.views("", &mut views);
    // Check everything before writing anything.
    let mut loaded = Vec::with_capacity(views.tensors.len());
    for (name, target) in &views.tensors {
        let t = file.tensor(name).map_err(|_| CheckpointError::Missing(name.clone()))?;
        let values: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if t.dtype() != Dtype::F32 || values.len() != target.len() {
            return Err(CheckpointError::Shape {
                name: name.clone(),
                found: values.len(),
                expected: target.len(),
            });
        }
        loaded.push(values);
    }
    let mut counters = Vec::with_capacity(views.counters.len());
    for (name, _) in &views.counters {
        let key = format!("counter.{name}");
        counters.push(
            metadata
                .get(&key)
                .and_then(|v| v.parse::<u64>().ok())
                .ok_or(CheckpointError::Metadata(key))?,
        );
    }
    for ((_, target), values) in views.tensors.iter_mut().zip(loaded) {
        **target = values;
    }
    for ((_, target), value) in views.counters.iter_mut().zip(counters) {
        **target = value;
    }
    Ok(metadata)
}
