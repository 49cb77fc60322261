//! The tabular problem file: JSON with `S, A, gamma, initial_state, absorbing_state, R, pi_b`,
//! optionally `T` (the true MDP, used to score a policy) and trajectories, lists of `[s, a, r, s']`
//! rows, found at a dotted key (default `trajectories`; the fixture uses `N10.trajectories`).
//!
//! Every field is checked: shapes, finite numbers, ids in range, probability rows summing to 1,
//! at least one non-empty trajectory. Errors name the field as a path such as
//! `N10.trajectories[3][1][0]`.

use serde_json::Value;

use crate::rl::tabular::mdp::FiniteMdp;
use crate::rl::tabular::model::{Trajectory, Transition, UnseenPairs};
use crate::rl::tabular::TabularProblem;

/// A problem file that failed validation: which field, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ProblemError {
    pub field: String,
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> ProblemError {
    ProblemError {
        field: field.into(),
        message: message.into(),
    }
}

/// Tolerance on a probability row's sum.
pub const ROW_SUM_TOLERANCE: f64 = 1e-6;

/// A validated tabular problem.
#[derive(Debug, Clone)]
pub struct TabularProblemFile {
    pub states: usize,
    pub actions: usize,
    pub gamma: f64,
    pub initial_state: usize,
    pub absorbing_state: Option<usize>,
    /// `R(s, a)`, row-major.
    pub reward: Vec<f64>,
    /// `mu(a|s)`, row-major.
    pub behaviour_policy: Vec<f64>,
    /// The true MDP if `T` was given.
    pub true_mdp: Option<FiniteMdp>,
    pub trajectories: Vec<Trajectory>,
}

impl TabularProblemFile {
    /// How the MLE model treats unseen pairs: the absorbing state if there is one.
    pub fn unseen(&self) -> UnseenPairs {
        self.absorbing_state
            .map_or(UnseenPairs::Terminal, UnseenPairs::Absorbing)
    }

    /// The data as the algorithms take it.
    pub fn problem(&self) -> TabularProblem<'_> {
        TabularProblem {
            states: self.states,
            actions: self.actions,
            gamma: self.gamma,
            initial_state: self.initial_state,
            reward: &self.reward,
            behaviour_policy: &self.behaviour_policy,
            trajectories: &self.trajectories,
            unseen: self.unseen(),
        }
    }

    /// Parse and validate JSON text.
    pub fn parse(text: &str, trajectories_key: &str) -> Result<Self, ProblemError> {
        let cleaned = non_finite_literals_to_null(text);
        let root: Value = serde_json::from_str(&cleaned).map_err(|e| err("<file>", format!("not valid JSON: {e}")))?;
        Self::from_value(&root, trajectories_key)
    }

    pub fn from_value(root: &Value, trajectories_key: &str) -> Result<Self, ProblemError> {
        let obj = root
            .as_object()
            .ok_or_else(|| err("<file>", "expected a JSON object"))?;
        let get = |k: &str| obj.get(k).ok_or_else(|| err(k, "missing"));
        let states = count(get("S")?, "S")?;
        let actions = count(get("A")?, "A")?;
        let gamma = number(get("gamma")?, "gamma")?;
        if !(0.0..1.0).contains(&gamma) {
            return Err(err("gamma", format!("must be in [0, 1), got {gamma}")));
        }
        let initial_state = index(get("initial_state")?, "initial_state", states)?;
        let absorbing_state = match obj.get("absorbing_state") {
            None | Some(Value::Null) => None,
            Some(v) => Some(index(v, "absorbing_state", states)?),
        };
        let reward = matrix(get("R")?, "R", states, actions)?;
        let behaviour_policy = matrix(get("pi_b")?, "pi_b", states, actions)?;
        for s in 0..states {
            let row = &behaviour_policy[s * actions..(s + 1) * actions];
            if let Some(a) = row.iter().position(|&p| p < 0.0) {
                return Err(err(format!("pi_b[{s}][{a}]"), "negative probability"));
            }
            let sum: f64 = row.iter().sum();
            if (sum - 1.0).abs() > ROW_SUM_TOLERANCE {
                return Err(err(format!("pi_b[{s}]"), format!("probabilities sum to {sum}, not 1")));
            }
        }
        let true_mdp = match obj.get("T") {
            None | Some(Value::Null) => None,
            Some(t) => Some(transitions(t, states, actions, gamma, initial_state, &reward)?),
        };
        let traj_value = lookup(root, trajectories_key)
            .ok_or_else(|| err(trajectories_key, "missing (no trajectories at this key)"))?;
        let trajectories = parse_trajectories(traj_value, trajectories_key, states, actions)?;
        Ok(TabularProblemFile {
            states,
            actions,
            gamma,
            initial_state,
            absorbing_state,
            reward,
            behaviour_policy,
            true_mdp,
            trajectories,
        })
    }
}

/// Python's `json` writes `NaN`, `Infinity` and `-Infinity` as bare words, which are not JSON.
/// Turn them into `null` (outside strings) so that validation can name the field they sit in.
pub fn non_finite_literals_to_null(text: &str) -> std::borrow::Cow<'_, str> {
    if !(text.contains("NaN") || text.contains("Infinity")) {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len());
    let (mut in_string, mut escaped) = (false, false);
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        if c == '"' {
            in_string = true;
        }
        let word = ["-Infinity", "Infinity", "NaN"]
            .into_iter()
            .find(|w| rest.starts_with(w));
        if let Some(w) = word {
            out.push_str("null");
            rest = &rest[w.len()..];
        } else {
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    std::borrow::Cow::Owned(out)
}

/// Follow a dotted key such as `N10.trajectories`.
pub fn lookup<'a>(root: &'a Value, dotted: &str) -> Option<&'a Value> {
    dotted.split('.').try_fold(root, |v, k| v.get(k))
}

fn number(v: &Value, field: &str) -> Result<f64, ProblemError> {
    let x = v
        .as_f64()
        .ok_or_else(|| err(field, format!("expected a number, got {}", kind(v))))?;
    if !x.is_finite() {
        return Err(err(field, "not a finite number"));
    }
    Ok(x)
}

/// [`super::json_kind`], saying why a null is there (the file's bare NaN / Infinity became null).
fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null (NaN or infinity are not allowed)",
        other => super::json_kind(other),
    }
}

fn count(v: &Value, field: &str) -> Result<usize, ProblemError> {
    match v.as_u64() {
        Some(n) if n >= 1 && n <= u32::MAX as u64 => Ok(n as usize),
        _ => Err(err(field, format!("expected a positive integer, got {v}"))),
    }
}

fn index(v: &Value, field: &str, bound: usize) -> Result<usize, ProblemError> {
    let i = v
        .as_u64()
        .or_else(|| v.as_f64().filter(|x| x.fract() == 0.0 && *x >= 0.0).map(|x| x as u64))
        .ok_or_else(|| err(field, format!("expected a non-negative integer id, got {v}")))?;
    if i as usize >= bound {
        return Err(err(field, format!("id {i} out of range (must be < {bound})")));
    }
    Ok(i as usize)
}

fn array<'a>(v: &'a Value, field: &str, len: Option<usize>) -> Result<&'a Vec<Value>, ProblemError> {
    let a = v
        .as_array()
        .ok_or_else(|| err(field, format!("expected an array, got {}", kind(v))))?;
    if let Some(n) = len {
        if a.len() != n {
            return Err(err(field, format!("expected {n} entries, got {}", a.len())));
        }
    }
    Ok(a)
}

fn matrix(v: &Value, field: &str, rows: usize, cols: usize) -> Result<Vec<f64>, ProblemError> {
    let mut out = Vec::with_capacity(rows * cols);
    for (i, row) in array(v, field, Some(rows))?.iter().enumerate() {
        let f = format!("{field}[{i}]");
        for (j, x) in array(row, &f, Some(cols))?.iter().enumerate() {
            out.push(number(x, &format!("{f}[{j}]"))?);
        }
    }
    Ok(out)
}

fn transitions(
    v: &Value,
    states: usize,
    actions: usize,
    gamma: f64,
    initial_state: usize,
    reward: &[f64],
) -> Result<FiniteMdp, ProblemError> {
    let mut dense = Vec::with_capacity(states);
    for (s, rows) in array(v, "T", Some(states))?.iter().enumerate() {
        let fs = format!("T[{s}]");
        let mut per_action = Vec::with_capacity(actions);
        for (a, row) in array(rows, &fs, Some(actions))?.iter().enumerate() {
            let fa = format!("{fs}[{a}]");
            let mut p = Vec::with_capacity(states);
            for (s2, x) in array(row, &fa, Some(states))?.iter().enumerate() {
                let x = number(x, &format!("{fa}[{s2}]"))?;
                if x < 0.0 {
                    return Err(err(format!("{fa}[{s2}]"), "negative probability"));
                }
                p.push(x);
            }
            let sum: f64 = p.iter().sum();
            if sum != 0.0 && (sum - 1.0).abs() > ROW_SUM_TOLERANCE {
                return Err(err(
                    fa,
                    format!("probabilities sum to {sum}, not 1 (or 0 for a terminal pair)"),
                ));
            }
            per_action.push(p);
        }
        dense.push(per_action);
    }
    Ok(FiniteMdp::from_dense(gamma, initial_state, &dense, reward.to_vec()))
}

fn parse_trajectories(v: &Value, field: &str, states: usize, actions: usize) -> Result<Vec<Trajectory>, ProblemError> {
    let episodes = array(v, field, None)?;
    if episodes.is_empty() {
        return Err(err(field, "empty trajectory list: at least one episode is needed"));
    }
    let mut out = Vec::with_capacity(episodes.len());
    for (i, ep) in episodes.iter().enumerate() {
        let fe = format!("{field}[{i}]");
        let steps = array(ep, &fe, None)?;
        if steps.is_empty() {
            return Err(err(fe, "empty episode"));
        }
        let mut traj = Vec::with_capacity(steps.len());
        for (t, row) in steps.iter().enumerate() {
            let ft = format!("{fe}[{t}]");
            let r = array(row, &ft, Some(4))?;
            traj.push(Transition {
                state: index(&r[0], &format!("{ft}[0] (state)"), states)?,
                action: index(&r[1], &format!("{ft}[1] (action)"), actions)?,
                reward: number(&r[2], &format!("{ft}[2] (reward)"))?,
                next_state: index(&r[3], &format!("{ft}[3] (next_state)"), states)?,
            });
        }
        out.push(traj);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Value {
        serde_json::json!({
            "S": 2, "A": 2, "gamma": 0.9, "initial_state": 0, "absorbing_state": 1,
            "R": [[0.0, 1.0], [0.0, 0.0]],
            "pi_b": [[0.5, 0.5], [0.5, 0.5]],
            "trajectories": [[[0, 1, 1.0, 1], [1, 0, 0.0, 1]]]
        })
    }

    fn field_of(v: &Value) -> String {
        TabularProblemFile::from_value(v, "trajectories").unwrap_err().field
    }

    #[test]
    fn a_valid_problem_parses() {
        let p = TabularProblemFile::from_value(&base(), "trajectories").unwrap();
        assert_eq!(p.trajectories[0].len(), 2);
        assert_eq!(p.unseen(), UnseenPairs::Absorbing(1));
    }

    #[test]
    fn a_state_id_out_of_range_names_its_row() {
        let mut v = base();
        v["trajectories"][0][1][3] = serde_json::json!(2);
        assert_eq!(field_of(&v), "trajectories[0][1][3] (next_state)");
    }

    #[test]
    fn a_probability_row_not_summing_to_one_is_rejected() {
        let mut v = base();
        v["pi_b"][1] = serde_json::json!([0.5, 0.4]);
        assert_eq!(field_of(&v), "pi_b[1]");
    }

    #[test]
    fn a_non_number_reward_is_rejected() {
        let mut v = base();
        v["R"][0][1] = Value::Null;
        assert_eq!(field_of(&v), "R[0][1]");
        let mut v = base();
        v["trajectories"][0][0][2] = serde_json::json!("NaN");
        assert_eq!(field_of(&v), "trajectories[0][0][2] (reward)");
    }

    #[test]
    fn a_bare_nan_literal_is_reported_at_its_field() {
        let text = base().to_string().replace("[0,1,1.0,1]", "[0,1,NaN,1]");
        assert!(text.contains("NaN"));
        let e = TabularProblemFile::parse(&text, "trajectories").unwrap_err();
        assert_eq!(e.field, "trajectories[0][0][2] (reward)");
    }

    #[test]
    fn an_empty_trajectory_list_is_rejected() {
        let mut v = base();
        v["trajectories"] = serde_json::json!([]);
        assert_eq!(field_of(&v), "trajectories");
        let mut v = base();
        v["trajectories"] = serde_json::json!([[]]);
        assert_eq!(field_of(&v), "trajectories[0]");
    }

    #[test]
    fn a_missing_key_and_a_bad_shape_are_named() {
        let mut v = base();
        v.as_object_mut().unwrap().remove("gamma");
        assert_eq!(field_of(&v), "gamma");
        let mut v = base();
        v["R"] = serde_json::json!([[0.0, 1.0]]);
        assert_eq!(field_of(&v), "R");
    }
}
