//! A tabular job's algorithm and parameters as clients send them (`POST /v1/jobs` `algorithm` and
//! `params`; the command line's `tabular solve` flags map onto the same object), validated into
//! the [`TabularAlgorithm`] of the engine plus the model settings: discount, start state, what
//! unseen pairs do, and the behaviour policy ("estimated" from counts, or an explicit table).
//!
//! Every parameter is checked against the dataset it will run on (`dof` at most S, `folds` at
//! most the number of episodes, a behaviour table of shape S x A whose rows sum to one), and a
//! parameter the algorithm does not take is an error, not silently ignored.

use serde_json::{Map, Value};

use crate::rl::tabular::algorithm::{TabularAlgorithm, DEFAULT_DELTA, DEFAULT_KAPPA, DEFAULT_N_WEDGE};
use crate::rl::tabular::{AlphaParameterisation, BopahConfig, Profile};

use super::problem::ROW_SUM_TOLERANCE;
use crate::vocabulary::{Algorithm, DatasetKind};

/// Discount used when a job does not give `gamma` (the paper's tabular experiments).
pub const DEFAULT_GAMMA: f64 = 0.95;

/// A bad algorithm name or parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ParamError {
    /// `algorithm`, or the parameter's name (`kappa`, `behaviour_policy[3]`, ...).
    pub field: String,
    pub message: String,
    pub kind: ParamErrorKind,
}

/// Why a job was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamErrorKind {
    /// A continuous algorithm on a tabular dataset.
    UnsupportedAlgorithm,
    /// A tabular algorithm on a continuous dataset.
    UnsupportedKind,
    InvalidParams,
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> ParamError {
    ParamError {
        field: field.into(),
        message: message.into(),
        kind: ParamErrorKind::InvalidParams,
    }
}

/// The dataset facts parameters are checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetShape {
    pub states: usize,
    pub actions: usize,
    pub episodes: usize,
}

/// Where the behaviour policy `mu(a|s)` comes from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BehaviourSource {
    /// `mu(a|s) = N(s, a) / N(s)` from the dataset's counts (uniform in unvisited states).
    Estimated,
    /// An S x A table, row-major.
    Explicit(Vec<f64>),
}

/// A validated tabular job.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TabularJobSpec {
    pub algorithm: TabularAlgorithm,
    pub gamma: f64,
    /// `None`: the most frequent first state of the dataset's episodes.
    pub initial_state: Option<usize>,
    /// Unseen pairs go here in the MLE model; `None`: they end the episode (value 0).
    pub absorbing_state: Option<usize>,
    pub behaviour_policy: BehaviourSource,
}

const COMMON: [&str; 4] = ["gamma", "initial_state", "absorbing_state", "behaviour_policy"];

fn allowed(algorithm: Algorithm) -> &'static [&'static str] {
    match algorithm {
        Algorithm::Bopah => &["dof", "profile", "folds", "max_iterations"],
        Algorithm::Ramdp => &["kappa"],
        Algorithm::RobustMdp => &["delta"],
        Algorithm::Spibb | Algorithm::SpibbLeq => &["n_wedge"],
        _ => &[],
    }
}

fn positive(params: &Map<String, Value>, field: &str, default: f64) -> Result<f64, ParamError> {
    match params.get(field) {
        None | Some(Value::Null) => Ok(default),
        Some(v) => match v.as_f64() {
            Some(x) if x.is_finite() && x > 0.0 => Ok(x),
            _ => Err(invalid(field, format!("must be a positive finite number, got {v}"))),
        },
    }
}

fn integer(params: &Map<String, Value>, field: &str, lo: usize, hi: usize) -> Result<Option<usize>, ParamError> {
    match params.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => match v.as_u64() {
            Some(x) if (lo as u64..=hi as u64).contains(&x) => Ok(Some(x as usize)),
            _ => Err(invalid(field, format!("must be an integer in [{lo}, {hi}], got {v}"))),
        },
    }
}

fn dof(params: &Map<String, Value>, states: usize) -> Result<usize, ParamError> {
    match params.get("dof") {
        None | Some(Value::Null) => Ok(1),
        Some(Value::String(s)) if s == "per-state" || s == "S" => Ok(states),
        Some(v) => match v.as_u64() {
            Some(d) if d >= 1 && d as usize <= states => Ok(d as usize),
            _ => Err(invalid(
                "dof",
                format!("expected an integer in [1, {states}] or \"per-state\", got {v}"),
            )),
        },
    }
}

fn behaviour(params: &Map<String, Value>, shape: DatasetShape) -> Result<BehaviourSource, ParamError> {
    let rows = match params.get("behaviour_policy") {
        None | Some(Value::Null) => return Ok(BehaviourSource::Estimated),
        Some(Value::String(s)) if s == "estimated" => return Ok(BehaviourSource::Estimated),
        Some(Value::Array(rows)) => rows,
        Some(v) => {
            return Err(invalid(
                "behaviour_policy",
                format!("expected \"estimated\" or an S x A table of probabilities, got {v}"),
            ))
        }
    };
    let (s_n, a_n) = (shape.states, shape.actions);
    if rows.len() != s_n {
        return Err(invalid(
            "behaviour_policy",
            format!("expected {s_n} rows (one per state), got {}", rows.len()),
        ));
    }
    let mut table = Vec::with_capacity(s_n * a_n);
    for (s, row) in rows.iter().enumerate() {
        let field = format!("behaviour_policy[{s}]");
        let row = row
            .as_array()
            .filter(|r| r.len() == a_n)
            .ok_or_else(|| invalid(&field, format!("expected a row of {a_n} probabilities")))?;
        let mut sum = 0.0;
        for (a, x) in row.iter().enumerate() {
            match x.as_f64() {
                Some(p) if p.is_finite() && (0.0..=1.0).contains(&p) => {
                    sum += p;
                    table.push(p);
                }
                _ => {
                    return Err(invalid(
                        format!("{field}[{a}]"),
                        format!("must be a probability, got {x}"),
                    ))
                }
            }
        }
        if (sum - 1.0).abs() > ROW_SUM_TOLERANCE {
            return Err(invalid(&field, format!("probabilities sum to {sum}, not 1")));
        }
    }
    Ok(BehaviourSource::Explicit(table))
}

/// Validate `algorithm` and `params` (a JSON object, or null for none) for a tabular dataset.
pub fn tabular_job_spec(
    algorithm: Algorithm,
    params: &Value,
    shape: DatasetShape,
) -> Result<TabularJobSpec, ParamError> {
    if algorithm.kind() != DatasetKind::Tabular {
        return Err(ParamError {
            field: "algorithm".into(),
            message: format!(
                "'{algorithm}' is a continuous-control algorithm and needs a continuous dataset (tabular algorithms: {})",
                Algorithm::choices_of(DatasetKind::Tabular)
            ),
            kind: ParamErrorKind::UnsupportedAlgorithm,
        });
    }
    let empty = Map::new();
    let params = match params {
        Value::Null => &empty,
        Value::Object(m) => m,
        v => return Err(invalid("params", format!("expected an object, got {v}"))),
    };
    for key in params.keys() {
        if !COMMON.contains(&key.as_str()) && !allowed(algorithm).contains(&key.as_str()) {
            let mut known: Vec<&str> = allowed(algorithm).to_vec();
            known.extend(COMMON);
            return Err(invalid(
                key.as_str(),
                format!(
                    "'{algorithm}' takes no parameter '{key}' (it takes {})",
                    known.join(", ")
                ),
            ));
        }
    }
    let last_state = shape.states.saturating_sub(1);
    let gamma = match params.get("gamma") {
        None | Some(Value::Null) => DEFAULT_GAMMA,
        Some(v) => match v.as_f64() {
            Some(g) if g.is_finite() && g > 0.0 && g < 1.0 => g,
            _ => return Err(invalid("gamma", format!("must be a number in (0, 1), got {v}"))),
        },
    };
    let algorithm = match algorithm {
        Algorithm::Bopah => {
            let profile: Profile = match params.get("profile") {
                None | Some(Value::Null) => Profile::Reference,
                Some(Value::String(s)) => s.parse().map_err(|e: String| invalid("profile", e))?,
                Some(v) => {
                    return Err(invalid(
                        "profile",
                        format!("expected \"reference\" or \"paper\", got {v}"),
                    ))
                }
            };
            let mut config = BopahConfig::new(profile);
            if shape.episodes < 2 {
                return Err(invalid(
                    "folds",
                    "BOPAH needs at least two episodes to split into train and validation folds",
                ));
            }
            if let Some(k) = integer(params, "folds", 2, shape.episodes)? {
                config.folds = k;
            }
            if let Some(m) = integer(params, "max_iterations", 0, 1_000_000)? {
                config.max_iterations = m;
            }
            TabularAlgorithm::Bopah {
                parameterisation: AlphaParameterisation::Tied {
                    states: shape.states,
                    dof: dof(params, shape.states)?,
                },
                config,
            }
        }
        Algorithm::BasicRl => TabularAlgorithm::BasicRl,
        Algorithm::Ramdp => TabularAlgorithm::Ramdp {
            kappa: positive(params, "kappa", DEFAULT_KAPPA)?,
        },
        Algorithm::RobustMdp => TabularAlgorithm::RobustMdp {
            delta: positive(params, "delta", DEFAULT_DELTA)?,
        },
        Algorithm::Spibb => TabularAlgorithm::Spibb {
            n_wedge: positive(params, "n_wedge", DEFAULT_N_WEDGE)?,
        },
        Algorithm::SpibbLeq => TabularAlgorithm::SpibbLeq {
            n_wedge: positive(params, "n_wedge", DEFAULT_N_WEDGE)?,
        },
        _ => unreachable!("a tabular algorithm, checked above"),
    };
    Ok(TabularJobSpec {
        algorithm,
        gamma,
        initial_state: integer(params, "initial_state", 0, last_state)?,
        absorbing_state: integer(params, "absorbing_state", 0, last_state)?,
        behaviour_policy: behaviour(params, shape)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn a(name: &str) -> Algorithm {
        name.parse().unwrap()
    }

    const SHAPE: DatasetShape = DatasetShape {
        states: 3,
        actions: 2,
        episodes: 4,
    };

    #[test]
    fn defaults_are_the_reference_profile_with_a_global_alpha() {
        let spec = tabular_job_spec(a("bopah"), &Value::Null, SHAPE).unwrap();
        match spec.algorithm {
            TabularAlgorithm::Bopah {
                parameterisation,
                config,
            } => {
                assert_eq!(parameterisation, AlphaParameterisation::Tied { states: 3, dof: 1 });
                assert_eq!(config, BopahConfig::new(Profile::Reference));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(spec.gamma, DEFAULT_GAMMA);
        assert_eq!(spec.behaviour_policy, BehaviourSource::Estimated);
    }

    #[test]
    fn bad_parameters_are_named() {
        let cases = [
            ("ramdp", json!({"kappa": -1}), "kappa"),
            ("ramdp", json!({"delta": 0.1}), "delta"),
            ("bopah", json!({"dof": 4}), "dof"),
            ("bopah", json!({"folds": 5}), "folds"),
            ("bopah", json!({"profile": "fast"}), "profile"),
            ("basic-rl", json!({"gamma": 1.0}), "gamma"),
            ("basic-rl", json!({"initial_state": 3}), "initial_state"),
            (
                "spibb",
                json!({"behaviour_policy": [[0.5, 0.5], [1.0, 0.0]]}),
                "behaviour_policy",
            ),
            (
                "spibb",
                json!({"behaviour_policy": [[0.5, 0.5], [1.0, 0.0], [0.5, 0.6]]}),
                "behaviour_policy[2]",
            ),
            (
                "spibb",
                json!({"behaviour_policy": [[0.5, 0.5], [1.0, 0.0], [0.5, "x"]]}),
                "behaviour_policy[2][1]",
            ),
            ("basic-rl", json!([1]), "params"),
        ];
        for (alg, params, field) in cases {
            let e = tabular_job_spec(a(alg), &params, SHAPE).unwrap_err();
            assert_eq!(e.field, field, "{alg} {params}: {e}");
            assert_eq!(e.kind, ParamErrorKind::InvalidParams);
        }
        assert!("nope"
            .parse::<Algorithm>()
            .unwrap_err()
            .to_string()
            .contains("unknown algorithm 'nope'"));
        assert_eq!(
            tabular_job_spec(a("klac"), &Value::Null, SHAPE).unwrap_err().kind,
            ParamErrorKind::UnsupportedAlgorithm
        );
    }

    #[test]
    fn an_explicit_behaviour_table_is_kept_row_major() {
        let spec = tabular_job_spec(
            a("spibb"),
            &json!({"behaviour_policy": [[0.5, 0.5], [1.0, 0.0], [0.25, 0.75]], "n_wedge": 2}),
            SHAPE,
        )
        .unwrap();
        assert_eq!(
            spec.behaviour_policy,
            BehaviourSource::Explicit(vec![0.5, 0.5, 1.0, 0.0, 0.25, 0.75])
        );
        assert_eq!(spec.algorithm, TabularAlgorithm::Spibb { n_wedge: 2.0 });
    }
}
