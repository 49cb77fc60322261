//! Logged tabular transitions as users upload them (the service's `POST /v1/datasets` rows):
//! JSON lines or CSV with `episode` (int or string), `step` (optional int), `state`, `action`,
//! `reward`, `next_state`, `terminal` (bool), `timeout` (optional bool) and `behaviour_prob`
//! (optional, the logged `mu(a|s)`).
//!
//! Every row is checked: types, finite numbers, ids in range (when `S` and `A` are given;
//! otherwise they are inferred as max + 1), steps strictly increasing within an episode, nothing
//! after a terminal or timeout row of the same episode, a behaviour probability in (0, 1]. The
//! first bad row is reported with its 1-based line (JSONL) or record (CSV) number and the field.
//! Rows of one episode need not be adjacent; episodes keep the order of their first row.

use std::collections::HashMap;
use std::io::BufRead;

use serde_json::Value;

use super::episodes::{self, EpisodeGrouper, EpisodeStep};
use super::limits::{DatasetLimits, Limit, LimitExceeded};
use super::{json_kind, json_row};
use crate::rl::tabular::model::{Trajectory, Transition};

/// What is wrong with an upload, so that callers can map it to a status code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetErrorKind {
    /// Not JSON lines / CSV at all (a line that is not JSON, a CSV record that cannot be read).
    Malformed,
    /// Well-formed but breaking a rule (type, range, finiteness, ordering, missing field).
    Invalid,
    /// No rows.
    Empty,
    /// Larger than the server takes (a count of states or actions, a vector's length).
    LimitExceeded(Limit),
}

/// The first bad row of an upload.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("row {row}, field `{field}`: {message}")]
pub struct DatasetError {
    /// 1-based line (JSONL) or data record (CSV); 0 for the dataset as a whole.
    pub row: usize,
    pub field: String,
    pub message: String,
    pub kind: DatasetErrorKind,
}

pub(crate) fn err(row: usize, field: &str, message: impl Into<String>) -> DatasetError {
    DatasetError {
        row,
        field: field.into(),
        message: message.into(),
        kind: DatasetErrorKind::Invalid,
    }
}

pub(crate) fn too_large(row: usize, field: &str, e: LimitExceeded) -> DatasetError {
    DatasetError {
        kind: DatasetErrorKind::LimitExceeded(e.kind),
        ..err(row, field, e.to_string())
    }
}

pub(crate) fn malformed(row: usize, field: &str, message: impl Into<String>) -> DatasetError {
    DatasetError {
        kind: DatasetErrorKind::Malformed,
        ..err(row, field, message)
    }
}

/// One validated logged step.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedStep {
    pub step: Option<i64>,
    pub state: usize,
    pub action: usize,
    pub reward: f64,
    pub next_state: usize,
    pub terminal: bool,
    pub timeout: bool,
    pub behaviour_prob: Option<f64>,
}

impl EpisodeStep for LoggedStep {
    fn step(&self) -> Option<i64> {
        self.step
    }
    fn reward(&self) -> f64 {
        self.reward
    }
    fn terminal(&self) -> bool {
        self.terminal
    }
    fn timeout(&self) -> bool {
        self.timeout
    }
}

/// One episode of tabular steps.
pub type Episode = episodes::Episode<LoggedStep>;

/// A validated tabular dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct TabularDataset {
    pub states: usize,
    pub actions: usize,
    pub episodes: Vec<Episode>,
}

impl TabularDataset {
    pub fn transitions(&self) -> usize {
        self.episodes.iter().map(|e| e.steps.len()).sum()
    }

    /// The episodes as the algorithms take them.
    pub fn trajectories(&self) -> Vec<Trajectory> {
        self.episodes
            .iter()
            .map(|e| {
                e.steps
                    .iter()
                    .map(|s| Transition {
                        state: s.state,
                        action: s.action,
                        reward: s.reward,
                        next_state: s.next_state,
                    })
                    .collect()
            })
            .collect()
    }
}

/// Declared state and action counts, if the uploader gave them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Dimensions {
    pub states: Option<usize>,
    pub actions: Option<usize>,
}

/// A row's fields before validation of the dataset as a whole.
struct RawRow {
    episode: String,
    step: LoggedStep,
}

/// Accumulates rows into episodes, checking the per-episode rules as rows arrive.
struct Builder {
    dims: Dimensions,
    limits: DatasetLimits,
    grouper: EpisodeGrouper<LoggedStep>,
    max_state: usize,
    max_action: usize,
}

impl Builder {
    /// Checks the declared counts against the limits first (row 0: the query).
    fn new(dims: Dimensions, limits: &DatasetLimits) -> Result<Self, DatasetError> {
        limits.check_tabular(dims.states, dims.actions).map_err(|e| {
            let field = if e.kind == Limit::Actions { "actions" } else { "states" };
            too_large(0, field, e)
        })?;
        Ok(Builder {
            dims,
            limits: *limits,
            grouper: EpisodeGrouper::default(),
            max_state: 0,
            max_action: 0,
        })
    }

    fn push(&mut self, row: usize, raw: RawRow) -> Result<(), DatasetError> {
        let s = &raw.step;
        if let Some(n) = self.dims.states {
            for (field, v) in [("state", s.state), ("next_state", s.next_state)] {
                if v >= n {
                    return Err(err(row, field, format!("state {v} out of range (states = {n})")));
                }
            }
        }
        if let Some(n) = self.dims.actions {
            if s.action >= n {
                return Err(err(
                    row,
                    "action",
                    format!("action {} out of range (actions = {n})", s.action),
                ));
            }
        }
        // The counts this row implies, checked before anything is sized by them.
        let (max_state, max_action) = (
            self.max_state.max(s.state).max(s.next_state),
            self.max_action.max(s.action),
        );
        let states = self.dims.states.unwrap_or(max_state + 1);
        let actions = self.dims.actions.unwrap_or(max_action + 1);
        if (max_state, max_action) != (self.max_state, self.max_action) {
            self.limits.check_tabular(Some(states), Some(actions)).map_err(|e| {
                let state_field = if s.next_state > s.state { "next_state" } else { "state" };
                let field = match e.kind {
                    Limit::Actions => "action",
                    Limit::StateActionPairs if max_state == self.max_state => "action",
                    _ => state_field,
                };
                too_large(row, field, e)
            })?;
        }
        (self.max_state, self.max_action) = (max_state, max_action);
        self.grouper.push(row, raw.episode, raw.step)
    }

    fn finish(self) -> Result<TabularDataset, DatasetError> {
        let episodes = self.grouper.episodes;
        if episodes.is_empty() {
            return Err(DatasetError {
                kind: DatasetErrorKind::Empty,
                ..err(0, "body", "no rows: the dataset is empty")
            });
        }
        Ok(TabularDataset {
            states: self.dims.states.unwrap_or(self.max_state + 1),
            actions: self.dims.actions.unwrap_or(self.max_action + 1),
            episodes,
        })
    }
}

fn id_field(obj: &serde_json::Map<String, Value>, row: usize, field: &str) -> Result<usize, DatasetError> {
    let v = obj.get(field).ok_or_else(|| err(row, field, "missing"))?;
    if v.is_array() {
        return Err(err(
            row,
            field,
            "a vector here, but the first row has integer ids (a tabular dataset): a dataset is either tabular or continuous",
        ));
    }
    match v.as_u64() {
        Some(x) if x <= u32::MAX as u64 => Ok(x as usize),
        _ => Err(err(
            row,
            field,
            format!("expected a non-negative integer id, got {} {v}", json_kind(v)),
        )),
    }
}

pub(crate) fn bool_field(
    obj: &serde_json::Map<String, Value>,
    row: usize,
    field: &str,
    required: bool,
) -> Result<bool, DatasetError> {
    match obj.get(field) {
        None | Some(Value::Null) if !required => Ok(false),
        None => Err(err(row, field, "missing")),
        Some(Value::Bool(b)) => Ok(*b),
        Some(v) => Err(err(
            row,
            field,
            format!("expected true or false, got {} {v}", json_kind(v)),
        )),
    }
}

fn finite(row: usize, field: &str, x: f64) -> Result<f64, DatasetError> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(err(row, field, format!("not a finite number ({x})")))
    }
}

/// The fields of a tabular row.
pub const TABULAR_FIELDS: [&str; 9] = [
    "episode",
    "step",
    "state",
    "action",
    "reward",
    "next_state",
    "terminal",
    "timeout",
    "behaviour_prob",
];

fn json_row(row: usize, obj: &serde_json::Map<String, Value>) -> Result<RawRow, DatasetError> {
    let (episode, step, reward) = (json_episode(obj, row)?, json_step(obj, row)?, json_reward(obj, row)?);
    let behaviour_prob = match obj.get("behaviour_prob") {
        None | Some(Value::Null) => None,
        Some(Value::Number(n)) => Some(probability(row, n.as_f64().unwrap_or(f64::NAN))?),
        Some(v) => {
            return Err(err(
                row,
                "behaviour_prob",
                format!("expected a number in (0, 1], got {} {v}", json_kind(v)),
            ))
        }
    };
    Ok(RawRow {
        episode,
        step: LoggedStep {
            step,
            state: id_field(obj, row, "state")?,
            action: id_field(obj, row, "action")?,
            reward,
            next_state: id_field(obj, row, "next_state")?,
            terminal: bool_field(obj, row, "terminal", true)?,
            timeout: bool_field(obj, row, "timeout", false)?,
            behaviour_prob,
        },
    })
}

/// The `episode` field: an integer or a non-empty string, as text.
pub(crate) fn json_episode(obj: &serde_json::Map<String, Value>, row: usize) -> Result<String, DatasetError> {
    match obj.get("episode") {
        Some(Value::Number(n)) if n.is_i64() || n.is_u64() => Ok(n.to_string()),
        Some(Value::String(s)) if !s.is_empty() => Ok(s.clone()),
        Some(v) => Err(err(
            row,
            "episode",
            format!("expected an integer or a non-empty string, got {} {v}", json_kind(v)),
        )),
        None => Err(err(row, "episode", "missing")),
    }
}

/// The optional `step` field: a non-negative integer.
pub(crate) fn json_step(obj: &serde_json::Map<String, Value>, row: usize) -> Result<Option<i64>, DatasetError> {
    match obj.get("step") {
        None | Some(Value::Null) => Ok(None),
        Some(v) => match v.as_i64() {
            Some(x) if x >= 0 => Ok(Some(x)),
            _ => Err(err(
                row,
                "step",
                format!("expected a non-negative integer, got {} {v}", json_kind(v)),
            )),
        },
    }
}

/// The `reward` field: a finite number (a bare NaN / Infinity arrives as null).
pub(crate) fn json_reward(obj: &serde_json::Map<String, Value>, row: usize) -> Result<f64, DatasetError> {
    match obj.get("reward") {
        Some(Value::Number(n)) => finite(row, "reward", n.as_f64().unwrap_or(f64::NAN)),
        Some(Value::Null) => Err(err(row, "reward", "not a finite number")),
        Some(v) => Err(err(
            row,
            "reward",
            format!("expected a finite number, got {} {v}", json_kind(v)),
        )),
        None => Err(err(row, "reward", "missing")),
    }
}

/// The column index of each header name of a CSV upload. A name given twice, or one that
/// `known` refuses, is an error (`expected` lists the columns for the message).
pub(crate) fn csv_columns<R: std::io::Read>(
    rdr: &mut csv::Reader<R>,
    known: &dyn Fn(&str) -> bool,
    expected: &str,
) -> Result<HashMap<String, usize>, DatasetError> {
    let headers = rdr
        .headers()
        .map_err(|e| malformed(0, "header", format!("cannot read the header: {e}")))?;
    let mut cols = HashMap::new();
    for (i, h) in headers.iter().enumerate() {
        let name = h.trim();
        if !known(name) {
            return Err(err(
                0,
                name,
                format!("unknown column `{name}` in the header (expected {expected}; pandas writes its index unless index=False)"),
            ));
        }
        if cols.insert(name.to_string(), i).is_some() {
            return Err(err(0, name, format!("the column `{name}` appears twice in the header")));
        }
    }
    Ok(cols)
}

/// A CSV boolean cell (`true`/`false`/`1`/`0`); absent is false unless `required`.
pub(crate) fn csv_bool(cell: Option<&str>, row: usize, field: &str, required: bool) -> Result<bool, DatasetError> {
    match cell {
        None if !required => Ok(false),
        None => Err(err(row, field, "missing")),
        Some(t) => match t.to_ascii_lowercase().as_str() {
            "true" | "1" => Ok(true),
            "false" | "0" => Ok(false),
            _ => Err(err(row, field, format!("expected true or false, got '{t}'"))),
        },
    }
}

/// The optional CSV `step` cell.
pub(crate) fn csv_step(cell: Option<&str>, row: usize) -> Result<Option<i64>, DatasetError> {
    cell.map(|t| {
        t.parse::<i64>()
            .ok()
            .filter(|x| *x >= 0)
            .ok_or_else(|| err(row, "step", format!("expected a non-negative integer, got '{t}'")))
    })
    .transpose()
}

fn probability(row: usize, p: f64) -> Result<f64, DatasetError> {
    if p.is_finite() && p > 0.0 && p <= 1.0 {
        Ok(p)
    } else {
        Err(err(row, "behaviour_prob", format!("must be in (0, 1], got {p}")))
    }
}

/// Parse JSON lines (blank lines are skipped). Bare `NaN`/`Infinity` are reported at their field.
pub fn parse_jsonl(
    reader: impl BufRead,
    dims: Dimensions,
    limits: &DatasetLimits,
) -> Result<TabularDataset, DatasetError> {
    let mut b = Builder::new(dims, limits)?;
    for (i, line) in reader.lines().enumerate() {
        let row = i + 1;
        let line = line.map_err(|e| malformed(row, "body", format!("cannot read: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        let cleaned = super::problem::non_finite_literals_to_null(&line);
        let obj = json_row::parse_object(&cleaned, row)?;
        json_row::only_known_keys(&obj, row, &TABULAR_FIELDS)?;
        // A field that was a bare NaN / Infinity is now null: name it.
        for f in ["reward", "behaviour_prob"] {
            if obj.get(f) == Some(&Value::Null) && cleaned.len() != line.len() {
                return Err(err(row, f, "not a finite number"));
            }
        }
        b.push(row, json_row(row, &obj)?)?;
    }
    b.finish()
}

fn csv_cell<'a>(rec: &'a csv::StringRecord, cols: &HashMap<String, usize>, field: &str) -> Option<&'a str> {
    cols.get(field)
        .and_then(|&i| rec.get(i))
        .map(str::trim)
        .filter(|s| !s.is_empty())
}

/// Parse CSV with a header row naming the columns (any order; optional columns may be absent).
pub fn parse_csv(
    reader: impl std::io::Read,
    dims: Dimensions,
    limits: &DatasetLimits,
) -> Result<TabularDataset, DatasetError> {
    let mut rdr = csv::ReaderBuilder::new().flexible(false).from_reader(reader);
    let cols = csv_columns(&mut rdr, &|c| TABULAR_FIELDS.contains(&c), &TABULAR_FIELDS.join(", "))?;
    for required in ["episode", "state", "action", "reward", "next_state", "terminal"] {
        if !cols.contains_key(required) {
            return Err(err(0, required, "missing column in the header"));
        }
    }
    let mut b = Builder::new(dims, limits)?;
    for (i, rec) in rdr.records().enumerate() {
        let row = i + 1;
        let rec = rec.map_err(|e| malformed(row, "row", format!("malformed CSV: {e}")))?;
        let get = |f: &str| csv_cell(&rec, &cols, f);
        let need = |f: &str| get(f).ok_or_else(|| err(row, f, "missing"));
        let id = |f: &str| -> Result<usize, DatasetError> {
            let t = need(f)?;
            t.parse::<u32>()
                .map(|x| x as usize)
                .map_err(|_| err(row, f, format!("expected a non-negative integer id, got '{t}'")))
        };
        let boolean = |f: &str, required: bool| csv_bool(get(f), row, f, required);
        let episode = need("episode")?.to_string();
        let step = csv_step(get("step"), row)?;
        let rt = need("reward")?;
        let reward = finite(
            row,
            "reward",
            rt.parse::<f64>()
                .map_err(|_| err(row, "reward", format!("expected a number, got '{rt}'")))?,
        )?;
        let behaviour_prob = match get("behaviour_prob") {
            None => None,
            Some(t) => Some(probability(
                row,
                t.parse::<f64>()
                    .map_err(|_| err(row, "behaviour_prob", format!("expected a number, got '{t}'")))?,
            )?),
        };
        let step = LoggedStep {
            step,
            state: id("state")?,
            action: id("action")?,
            reward,
            next_state: id("next_state")?,
            terminal: boolean("terminal", true)?,
            timeout: boolean("timeout", false)?,
            behaviour_prob,
        };
        b.push(row, RawRow { episode, step })?;
    }
    b.finish()
}
