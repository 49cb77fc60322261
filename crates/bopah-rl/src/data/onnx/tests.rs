//! The exported graphs, read back from their bytes and run by a small interpreter of the ONNX
//! operators they use (written from the operator specifications, not from the policy code),
//! against the policy's own answers: the mean action, the Gaussian, a reparameterised draw,
//! the decoded latent, the greedy action. onnxruntime checks the same
//! files from Python (`clients/python/tests`).

use std::collections::HashMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::proto::*;
use super::*;
use crate::rl::continuous::policy::{CandidateRanking, RankingRule, Standardiser};
use crate::rl::continuous::tanh_gaussian::{sample as squashed_sample, LOG_STD_MAX, LOG_STD_MIN};
use crate::rl::continuous::vae::{decode, VAE_LATENT_CLIP};
use crate::rl::tabular::policy::ActMode;

/// A dense row-major tensor of f64 (every element type the graphs use fits).
#[derive(Debug, Clone)]
struct T {
    dims: Vec<usize>,
    data: Vec<f64>,
}

fn tensor(t: &TensorProto) -> T {
    let data = match t.data_type {
        FLOAT => t.float_data.iter().map(|&x| f64::from(x)).collect(),
        INT64 => t.int64_data.iter().map(|&x| x as f64).collect(),
        DOUBLE => t.double_data.clone(),
        other => panic!("element type {other}"),
    };
    T {
        dims: t.dims.iter().map(|&d| d as usize).collect(),
        data,
    }
}

/// Numpy-style broadcasting of a binary elementwise operator (shapes here: equal, a scalar, or
/// a trailing vector).
fn broadcast(a: &T, b: &T, f: impl Fn(f64, f64) -> f64) -> T {
    let (big, n) = if a.data.len() >= b.data.len() {
        (a, a.data.len())
    } else {
        (b, b.data.len())
    };
    let at = |t: &T, i: usize| t.data[i % t.data.len()];
    T {
        dims: big.dims.clone(),
        data: (0..n).map(|i| f(at(a, i), at(b, i))).collect(),
    }
}

fn attr(node: &NodeProto, name: &str) -> Option<i64> {
    node.attribute.iter().find(|a| a.name == name).map(|a| a.i)
}

/// Runs the graph on its inputs, rounding to f32 after each float operator as a float32
/// runtime does.
fn run(bytes: &[u8], inputs: Vec<(&str, T)>) -> HashMap<String, T> {
    let model = ModelProto::decode(bytes).expect("the model decodes");
    assert_eq!((model.ir_version, model.opset_import[0].version), (IR_VERSION, OPSET));
    let graph = model.graph.expect("a graph");
    let mut values: HashMap<String, T> = graph.initializer.iter().map(|t| (t.name.clone(), tensor(t))).collect();
    let float = graph.input[0]
        .r#type
        .as_ref()
        .unwrap()
        .tensor_type
        .as_ref()
        .unwrap()
        .elem_type
        == FLOAT;
    let declared: Vec<&str> = graph.input.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(
        declared,
        inputs.iter().map(|(n, _)| *n).collect::<Vec<_>>(),
        "the graph's inputs"
    );
    for (name, t) in inputs {
        values.insert(name.to_string(), t);
    }
    let round = |t: T| {
        if float {
            T {
                dims: t.dims,
                data: t.data.iter().map(|&x| f64::from(x as f32)).collect(),
            }
        } else {
            t
        }
    };
    for node in &graph.node {
        let x = |i: usize| values[&node.input[i]].clone();
        let out = match node.op_type.as_str() {
            "Sub" => broadcast(&x(0), &x(1), |a, b| a - b),
            "Div" => broadcast(&x(0), &x(1), |a, b| a / b),
            "Add" => broadcast(&x(0), &x(1), |a, b| a + b),
            "Mul" => broadcast(&x(0), &x(1), |a, b| a * b),
            "Relu" => broadcast(&x(0), &x(0), |a, _| a.max(0.0)),
            "Tanh" => broadcast(&x(0), &x(0), |a, _| a.tanh()),
            "Exp" => broadcast(&x(0), &x(0), |a, _| a.exp()),
            "Clip" => {
                let (lo, hi) = (x(1).data[0], x(2).data[0]);
                broadcast(&x(0), &x(0), |a, _| a.clamp(lo, hi))
            }
            "MatMul" => {
                let (a, b) = (x(0), x(1));
                let (n, k, m) = (a.dims[0], a.dims[1], b.dims[1]);
                assert_eq!(b.dims[0], k, "{}: inner sizes", node.name);
                let mut data = vec![0.0; n * m];
                for i in 0..n {
                    for j in 0..m {
                        data[i * m + j] = (0..k).map(|p| a.data[i * k + p] * b.data[p * m + j]).sum();
                    }
                }
                T { dims: vec![n, m], data }
            }
            "Slice" => {
                let (a, start, end) = (x(0), x(1).data[0] as usize, x(2).data[0] as usize);
                assert_eq!(x(3).data, vec![1.0], "slices along axis 1");
                let cols = a.dims[1];
                let data = a.data.chunks(cols).flat_map(|r| r[start..end].to_vec()).collect();
                T {
                    dims: vec![a.dims[0], end - start],
                    data,
                }
            }
            "Concat" => {
                assert_eq!(attr(node, "axis"), Some(1));
                let (a, b) = (x(0), x(1));
                let (ca, cb) = (a.dims[1], b.dims[1]);
                let data = a
                    .data
                    .chunks(ca)
                    .zip(b.data.chunks(cb))
                    .flat_map(|(p, q)| p.iter().chain(q).copied().collect::<Vec<_>>())
                    .collect();
                T {
                    dims: vec![a.dims[0], ca + cb],
                    data,
                }
            }
            "Gather" => {
                assert_eq!(attr(node, "axis"), Some(0));
                let (table, idx) = (x(0), x(1));
                let cols = table.dims[1];
                let data = idx
                    .data
                    .iter()
                    .flat_map(|&i| table.data[i as usize * cols..(i as usize + 1) * cols].to_vec())
                    .collect();
                T {
                    dims: vec![idx.data.len(), cols],
                    data,
                }
            }
            "ArgMax" => {
                assert_eq!((attr(node, "axis"), attr(node, "keepdims")), (Some(1), Some(0)));
                let a = x(0);
                let data = a
                    .data
                    .chunks(a.dims[1])
                    .map(|r| {
                        r.iter()
                            .enumerate()
                            .fold(0, |best, (j, v)| if *v > r[best] { j } else { best }) as f64
                    })
                    .collect();
                T {
                    dims: vec![a.dims[0]],
                    data,
                }
            }
            other => panic!("operator {other} is not one the exporter uses"),
        };
        let out = if node.op_type == "ArgMax" || node.op_type == "Gather" {
            out
        } else {
            round(out)
        };
        values.insert(node.output[0].clone(), out);
    }
    graph
        .output
        .iter()
        .map(|o| (o.name.clone(), values[&o.name].clone()))
        .collect()
}

fn info() -> ModelInfo {
    ModelInfo {
        policy_id: "00000000-0000-0000-0000-000000000001".into(),
        algorithm: "test".into(),
    }
}

fn observations(rng: &mut ChaCha8Rng, rows: usize, od: usize) -> Vec<f32> {
    use rand::Rng;
    (0..rows * od).map(|_| rng.gen_range(-3.0f32..3.0)).collect()
}

fn policy(head: PolicyHead, od: usize, ad: usize, perturbation: bool, rng: &mut ChaCha8Rng) -> ContinuousPolicy {
    let (input, out) = match head {
        PolicyHead::TanhGaussian => (od, 2 * ad),
        PolicyHead::VaeDecoder { latent_dim } => (od + latent_dim, ad),
    };
    let mut actor = Mlp::new(&[input, 16, 16, out], rng);
    // Non-zero biases, so that a wrongly placed bias shows.
    for p in actor.params.iter_mut() {
        *p += 0.05;
    }
    let ranking = perturbation.then(|| CandidateRanking {
        critic: Mlp::new(&[od + ad, 8, 1], rng),
        more_critics: Vec::new(),
        candidates: 10,
        perturbation: Some((Mlp::new(&[od + ad, 12, ad], rng), 0.05)),
        rule: RankingRule::PolicyOwn,
    });
    ContinuousPolicy {
        actor,
        head,
        observations: Standardiser {
            mean: (0..od).map(|i| 0.3 * i as f32 - 0.2).collect(),
            std: (0..od).map(|i| 0.5 + 0.25 * i as f32).collect(),
        },
        max_action: 2.0,
        ranking,
    }
}

fn floats(rows: usize, cols: usize, data: &[f32]) -> T {
    T {
        dims: vec![rows, cols],
        data: data.iter().map(|&x| f64::from(x)).collect(),
    }
}

fn largest_difference(got: &T, expected: &[f32]) -> f64 {
    assert_eq!(got.data.len(), expected.len());
    got.data
        .iter()
        .zip(expected)
        .map(|(g, e)| (g - f64::from(*e)).abs())
        .fold(0.0, f64::max)
}

/// The graph's outputs for `obs` (`rows` of them) and `noise`.
fn outputs(policy: &ContinuousPolicy, obs: &[f32], noise: &[f32]) -> HashMap<String, T> {
    let (od, rows) = (policy.observation_dim(), obs.len() / policy.observation_dim());
    run(
        &continuous_policy_model(policy, &info()),
        vec![
            ("observation", floats(rows, od, obs)),
            ("noise", floats(rows, noise.len() / rows, noise)),
        ],
    )
}

/// Zero noise gives `act`'s mean mode.
fn assert_zero_noise_is_the_mean_action(policy: &ContinuousPolicy, noise_dim: usize, rng: &mut ChaCha8Rng) {
    let (od, rows) = (policy.observation_dim(), 7);
    let obs = observations(rng, rows, od);
    let out = outputs(policy, &obs, &vec![0.0; rows * noise_dim]);
    assert_eq!(out["action"].dims, vec![rows, policy.action_dim()]);
    let expected: Vec<f32> = obs.chunks(od).flat_map(|o| policy.mean_action(o, rng)).collect();
    let worst = largest_difference(&out["action"], &expected);
    assert!(worst < 1e-5, "largest difference {worst}");
}

fn noise(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| 1.5 * crate::rl::continuous::standard_normal(rng))
        .collect()
}

#[test]
fn tanh_gaussian_graph_gives_the_gaussian_and_the_reparameterised_action() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (od, ad, rows) = (3, 2, 9);
    let mut p = policy(PolicyHead::TanhGaussian, od, ad, false, &mut rng);
    // Push some raw log-stds past the clamp, so that the Clip shows.
    let last_bias = p.actor.params.len() - 2 * ad;
    p.actor.params[last_bias + ad] = 4.0;
    p.actor.params[last_bias + ad + 1] = -30.0;
    assert_zero_noise_is_the_mean_action(&p, ad, &mut rng);
    let obs = observations(&mut rng, rows, od);
    let eps = noise(&mut rng, rows * ad);
    let out = outputs(&p, &obs, &eps);
    let (mut mean, mut log_std, mut action) = (Vec::new(), Vec::new(), Vec::new());
    for (o, e) in obs.chunks(od).zip(eps.chunks(ad)) {
        let (m, ls) = p.gaussian(o);
        for j in 0..ad {
            action.push(p.max_action * squashed_sample(m[j], ls[j], e[j]).action);
        }
        mean.extend(m);
        log_std.extend(ls);
    }
    assert!(log_std.contains(&LOG_STD_MAX) && log_std.contains(&LOG_STD_MIN));
    for (name, expected) in [("mean", &mean), ("log_std", &log_std), ("action", &action)] {
        let worst = largest_difference(&out[name], expected);
        assert!(worst < 1e-5, "{name}: largest difference {worst}");
    }
}

#[test]
fn vae_decoder_graph_decodes_the_clipped_latent() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (od, latent, rows) = (5, 4, 8);
    let p = policy(PolicyHead::VaeDecoder { latent_dim: latent }, od, 2, false, &mut rng);
    assert_zero_noise_is_the_mean_action(&p, latent, &mut rng);
    let obs = observations(&mut rng, rows, od);
    let z = noise(&mut rng, rows * latent);
    assert!(
        z.iter().any(|v| v.abs() > VAE_LATENT_CLIP),
        "some latents reach the clip"
    );
    let out = outputs(&p, &obs, &z);
    assert!(!out.contains_key("mean"), "a decoder has no density");
    let expected: Vec<f32> = obs
        .chunks(od)
        .zip(z.chunks(latent))
        .flat_map(|(o, z)| {
            let clipped: Vec<f32> = z.iter().map(|v| v.clamp(-VAE_LATENT_CLIP, VAE_LATENT_CLIP)).collect();
            decode(&p.actor, &p.observations.apply(o), &clipped)
                .into_iter()
                .map(|a| a * p.max_action)
                .collect::<Vec<_>>()
        })
        .collect();
    let worst = largest_difference(&out["action"], &expected);
    assert!(worst < 1e-5, "largest difference {worst}");
}

#[test]
fn bcq_graph_adds_the_clipped_perturbation() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut p = policy(PolicyHead::VaeDecoder { latent_dim: 2 }, 3, 1, true, &mut rng);
    // A perturbation large enough to reach the clip on some rows.
    if let Some(r) = p.ranking.as_mut() {
        r.perturbation.as_mut().unwrap().1 = 1.5;
    }
    assert_zero_noise_is_the_mean_action(&p, 2, &mut rng);
}

#[test]
fn tabular_graph_gives_the_table_rows_and_the_first_most_probable_action() {
    // State 1 ties actions 0 and 2: greedy takes the first.
    let probabilities = vec![0.1, 0.7, 0.2, 0.4, 0.2, 0.4, 0.0, 0.0, 1.0];
    let p = TabularPolicy::new(3, 3, probabilities.clone()).unwrap();
    let states = [2.0, 0.0, 1.0, 1.0];
    let out = run(
        &tabular_policy_model(&p, &info()),
        vec![(
            "state",
            T {
                dims: vec![4],
                data: states.to_vec(),
            },
        )],
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for (i, &s) in states.iter().enumerate() {
        let s = s as usize;
        assert_eq!(&out["probabilities"].data[i * 3..(i + 1) * 3], p.row(s));
        assert_eq!(
            out["action"].data[i] as usize,
            p.act(s, ActMode::Greedy, &mut rng).action
        );
    }
}

#[test]
fn metadata_names_the_format_policy_and_sizes() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let p = policy(PolicyHead::TanhGaussian, 3, 1, false, &mut rng);
    let model = ModelProto::decode(&continuous_policy_model(&p, &info())[..]).unwrap();
    let meta: HashMap<_, _> = model
        .metadata_props
        .iter()
        .map(|e| (e.key.as_str(), e.value.as_str()))
        .collect();
    assert_eq!(meta["format"], "bopah.onnx-policy");
    assert_eq!(meta["policy_id"], info().policy_id);
    assert_eq!(
        (meta["observation_dim"], meta["action_dim"], meta["max_action"]),
        ("3", "1", "2")
    );
}
