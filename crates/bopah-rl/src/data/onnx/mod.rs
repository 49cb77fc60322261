//! A trained policy as an ONNX model (opset 17), so that it runs where the service does not:
//! onnxruntime in Python, C++, the browser, or an embedded controller.
//!
//! - A tanh-Gaussian actor (AC-BOPAH, KLAC, BC, BEAR; §6.2): inputs `observation` (float32,
//!   `[batch, observation_dim]`, raw units) and `noise` (float32, `[batch, action_dim]`,
//!   standard normal draws); the graph standardises the observation with the train split's
//!   statistics, runs the actor's MLP (`MatMul`, `Add`, `Relu`), and outputs `mean` and
//!   `log_std` (the pre-tanh Gaussian, the log-std clamped to [-20, 2] as the trainer does) and
//!   `action = max_action * tanh(mean + exp(log_std) * noise)`. Zero noise gives `act`'s
//!   `mean` mode; standard normal noise a draw of `sample` mode (for BEAR, a draw from its
//!   actor rather than its best-of-10 rule).
//! - A VAE decoder (VAE-BC, BCQ): `noise` is the latent (`[batch, latent_dim]`, clipped to
//!   [-0.5, 0.5] inside the graph, as the decoder is sampled), `action = max_action *
//!   tanh(D(s, z))`; BCQ's perturbation follows, `clip(a + Phi tanh(f(s, a)), -1, 1)`. Zero noise
//!   gives the `mean` mode. There is no density, so no `mean` or `log_std` output; BCQ's
//!   best-of-10 rule needs its critic and is not part of the graph.
//! - A tabular policy is its table: input `state` (int64, `[batch]`), outputs `probabilities`
//!   (float64 `pi(.|s)`, `[batch, A]`) and `action` (int64, the most probable action, the first
//!   on ties, as `mode: "greedy"`).
//!
//! The model's metadata names the format (`bopah.onnx-policy`), the algorithm, the policy id
//! and the sizes.

pub mod proto;

use prost::Message;

use crate::rl::continuous::mlp::Mlp;
use crate::rl::continuous::policy::{ContinuousPolicy, PolicyHead};
use crate::rl::continuous::tanh_gaussian::{LOG_STD_MAX, LOG_STD_MIN};
use crate::rl::continuous::vae::VAE_LATENT_CLIP;
use crate::rl::tabular::policy::TabularPolicy;
use proto::*;

/// The operator set the graphs are written against.
pub const OPSET: i64 = 17;
/// ONNX IR version 8 (onnx 1.10 and later read it).
pub const IR_VERSION: i64 = 8;

/// A serialised model read back (`None` if the bytes are not one).
pub fn read_model(bytes: &[u8]) -> Option<ModelProto> {
    ModelProto::decode(bytes).ok()
}

/// Who a model is for, written into its metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    pub policy_id: String,
    pub algorithm: String,
}

/// The ONNX model of a continuous policy, serialised.
pub fn continuous_policy_model(policy: &ContinuousPolicy, info: &ModelInfo) -> Vec<u8> {
    let (od, ad) = (policy.observation_dim(), policy.action_dim());
    let mut g = Graph::default();
    g.floats("observation_mean", &[od as i64], &policy.observations.mean);
    g.floats("observation_std", &[od as i64], &policy.observations.std);
    g.node("Sub", &["observation", "observation_mean"], "centred", vec![]);
    g.node("Div", &["centred", "observation_std"], "standardised", vec![]);
    let mut outputs = vec![value_info("action", FLOAT, &[None, Some(ad as i64)])];
    let (squashed, noise_dim) = match policy.head {
        PolicyHead::TanhGaussian => {
            let out = g.mlp("actor", &policy.actor, "standardised");
            g.ints("mean_starts", &[0]);
            g.ints("mean_ends", &[ad as i64]);
            g.ints("log_std_ends", &[2 * ad as i64]);
            g.ints("slice_axes", &[1]);
            g.node(
                "Slice",
                &[&out, "mean_starts", "mean_ends", "slice_axes"],
                "mean",
                vec![],
            );
            g.node(
                "Slice",
                &[&out, "mean_ends", "log_std_ends", "slice_axes"],
                "raw_log_std",
                vec![],
            );
            g.floats("log_std_min", &[], &[LOG_STD_MIN]);
            g.floats("log_std_max", &[], &[LOG_STD_MAX]);
            g.node(
                "Clip",
                &["raw_log_std", "log_std_min", "log_std_max"],
                "log_std",
                vec![],
            );
            g.node("Exp", &["log_std"], "std", vec![]);
            g.node("Mul", &["std", "noise"], "scaled_noise", vec![]);
            g.node("Add", &["mean", "scaled_noise"], "pre_tanh", vec![]);
            g.node("Tanh", &["pre_tanh"], "squashed", vec![]);
            outputs.push(value_info("mean", FLOAT, &[None, Some(ad as i64)]));
            outputs.push(value_info("log_std", FLOAT, &[None, Some(ad as i64)]));
            ("squashed".to_string(), ad)
        }
        PolicyHead::VaeDecoder { latent_dim } => {
            g.floats("latent_min", &[], &[-VAE_LATENT_CLIP]);
            g.floats("latent_max", &[], &[VAE_LATENT_CLIP]);
            g.node("Clip", &["noise", "latent_min", "latent_max"], "latent", vec![]);
            g.node(
                "Concat",
                &["standardised", "latent"],
                "decoder_input",
                vec![int("axis", 1)],
            );
            let out = g.mlp("decoder", &policy.actor, "decoder_input");
            g.node("Tanh", &[&out], "decoded", vec![]);
            ("decoded".to_string(), latent_dim)
        }
    };
    let squashed = match policy.ranking.as_ref().and_then(|r| r.perturbation.as_ref()) {
        Some((net, phi)) => {
            g.node(
                "Concat",
                &["standardised", &squashed],
                "perturbation_input",
                vec![int("axis", 1)],
            );
            let raw = g.mlp("perturbation", net, "perturbation_input");
            g.node("Tanh", &[&raw], "perturbation_tanh", vec![]);
            g.floats("phi", &[], &[*phi]);
            g.node("Mul", &["perturbation_tanh", "phi"], "perturbation", vec![]);
            g.node("Add", &[&squashed, "perturbation"], "perturbed", vec![]);
            g.floats("lowest", &[], &[-1.0]);
            g.floats("highest", &[], &[1.0]);
            g.node("Clip", &["perturbed", "lowest", "highest"], "clipped", vec![]);
            "clipped".to_string()
        }
        None => squashed,
    };
    g.floats("max_action", &[], &[policy.max_action]);
    g.node("Mul", &[&squashed, "max_action"], "action", vec![]);
    let inputs = vec![
        value_info("observation", FLOAT, &[None, Some(od as i64)]),
        value_info("noise", FLOAT, &[None, Some(noise_dim as i64)]),
    ];
    let sizes = [("observation_dim", od), ("action_dim", ad), ("noise_dim", noise_dim)];
    model(g, inputs, outputs, info, &sizes, policy.max_action)
}

/// The ONNX model of a tabular policy's table and its greedy action, serialised.
pub fn tabular_policy_model(policy: &TabularPolicy, info: &ModelInfo) -> Vec<u8> {
    let (s, a) = (policy.states as i64, policy.actions as i64);
    let mut g = Graph::default();
    g.initializer.push(TensorProto {
        dims: vec![s, a],
        data_type: DOUBLE,
        double_data: policy.probabilities.clone(),
        name: "pi".into(),
        ..Default::default()
    });
    g.node("Gather", &["pi", "state"], "probabilities", vec![int("axis", 0)]);
    g.node(
        "ArgMax",
        &["probabilities"],
        "action",
        vec![int("axis", 1), int("keepdims", 0)],
    );
    let inputs = vec![value_info("state", INT64, &[None])];
    let outputs = vec![
        value_info("probabilities", DOUBLE, &[None, Some(a)]),
        value_info("action", INT64, &[None]),
    ];
    let sizes = [("states", policy.states), ("actions", policy.actions)];
    model(g, inputs, outputs, info, &sizes, 0.0)
}

fn model(
    g: Graph,
    input: Vec<ValueInfoProto>,
    output: Vec<ValueInfoProto>,
    info: &ModelInfo,
    sizes: &[(&str, usize)],
    max_action: f32,
) -> Vec<u8> {
    let mut metadata = vec![
        ("format", "bopah.onnx-policy".to_string()),
        ("policy_id", info.policy_id.clone()),
        ("algorithm", info.algorithm.clone()),
    ];
    metadata.extend(sizes.iter().map(|(k, v)| (*k, v.to_string())));
    if max_action > 0.0 {
        metadata.push(("max_action", max_action.to_string()));
    }
    ModelProto {
        ir_version: IR_VERSION,
        producer_name: "bopah".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: format!("bopah {} policy {}", info.algorithm, info.policy_id),
        graph: Some(GraphProto {
            node: g.nodes,
            name: "policy".into(),
            initializer: g.initializer,
            doc_string: String::new(),
            input,
            output,
        }),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        metadata_props: metadata
            .into_iter()
            .map(|(key, value)| StringStringEntryProto { key: key.into(), value })
            .collect(),
    }
    .encode_to_vec()
}

/// Nodes and constant tensors, in the order they are added (topological by construction).
#[derive(Default)]
struct Graph {
    nodes: Vec<NodeProto>,
    initializer: Vec<TensorProto>,
}

impl Graph {
    fn node(&mut self, op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) {
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.to_string()],
            name: format!("{output}_{}", op.to_lowercase()),
            op_type: op.into(),
            attribute,
        });
    }

    fn floats(&mut self, name: &str, dims: &[i64], data: &[f32]) {
        self.initializer.push(TensorProto {
            dims: dims.to_vec(),
            data_type: FLOAT,
            float_data: data.to_vec(),
            name: name.into(),
            ..Default::default()
        });
    }

    fn ints(&mut self, name: &str, data: &[i64]) {
        self.initializer.push(TensorProto {
            dims: vec![data.len() as i64],
            data_type: INT64,
            int64_data: data.to_vec(),
            name: name.into(),
            ..Default::default()
        });
    }

    /// `net` applied to `input` (`x W + b`, ReLU between layers, as [`Mlp::forward`]).
    /// Returns the output's name.
    fn mlp(&mut self, prefix: &str, net: &Mlp, input: &str) -> String {
        let layers = net.sizes.len() - 1;
        let mut x = input.to_string();
        let mut offset = 0;
        for l in 0..layers {
            let (fan_in, fan_out) = (net.sizes[l], net.sizes[l + 1]);
            let weights = &net.params[offset..offset + fan_in * fan_out];
            let bias = &net.params[offset + fan_in * fan_out..offset + fan_in * fan_out + fan_out];
            offset += fan_in * fan_out + fan_out;
            let (w, b) = (format!("{prefix}_w{l}"), format!("{prefix}_b{l}"));
            self.floats(&w, &[fan_in as i64, fan_out as i64], weights);
            self.floats(&b, &[fan_out as i64], bias);
            let product = format!("{prefix}_product{l}");
            let affine = format!("{prefix}_affine{l}");
            self.node("MatMul", &[&x, &w], &product, vec![]);
            self.node("Add", &[&product, &b], &affine, vec![]);
            x = if l + 1 < layers {
                let relu = format!("{prefix}_relu{l}");
                self.node("Relu", &[&affine], &relu, vec![]);
                relu
            } else {
                affine
            };
        }
        x
    }
}

fn int(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i,
        r#type: ATTRIBUTE_INT,
        ..Default::default()
    }
}

/// A tensor's name, element type and shape (`None`: the batch dimension).
fn value_info(name: &str, elem_type: i32, dims: &[Option<i64>]) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type,
                shape: Some(TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|d| Dimension {
                            value: Some(match d {
                                Some(n) => DimensionValue::DimValue(*n),
                                None => DimensionValue::DimParam("batch".into()),
                            }),
                        })
                        .collect(),
                }),
            }),
        }),
        doc_string: String::new(),
    }
}

#[cfg(test)]
mod tests;
