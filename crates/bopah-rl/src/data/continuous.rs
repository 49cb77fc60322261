//! Continuous-control datasets (vector states and actions), uploaded as JSON lines or CSV rows
//! (`state`, `action`, `next_state` as arrays in JSONL; `state_0..`, `action_0..`,
//! `next_state_0..` columns in CSV) or as a D4RL-style `.npz` (`observations`, `actions`,
//! `rewards`, `next_observations`, `terminals`, `timeouts`). Dimensions are fixed by the first
//! row (or the arrays' shapes) and every row is checked against them; numbers must be finite;
//! the episode rules are those of [`super::episodes`].

use std::io::{BufRead, Read, Seek};

use serde_json::Value;

use super::dataset::{
    bool_field, csv_bool, csv_columns, csv_step, err, json_episode, json_reward, json_step, malformed, too_large,
    DatasetError, DatasetErrorKind, TABULAR_FIELDS,
};
use super::episodes::{Episode, EpisodeGrouper, EpisodeStep};
use super::limits::DatasetLimits;
use super::{json_kind, json_row};

/// The fields of a continuous JSON-lines row: the tabular ones but the last, `behaviour_prob`.
pub const FIELDS: &[&str] = TABULAR_FIELDS.split_at(TABULAR_FIELDS.len() - 1).0;

/// One validated logged step with vector state and action.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousStep {
    pub step: Option<i64>,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: f64,
    pub next_state: Vec<f32>,
    pub terminal: bool,
    pub timeout: bool,
}

impl EpisodeStep for ContinuousStep {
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

/// A validated continuous dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousDataset {
    pub observation_dim: usize,
    pub action_dim: usize,
    pub episodes: Vec<Episode<ContinuousStep>>,
    /// Rows left out because their next observation is not in the data: in an NPZ without
    /// `next_observations`, a row cut by a timeout or by the end of the file (0 otherwise).
    pub dropped_rows: usize,
}

impl ContinuousDataset {
    /// The dataset an upload of these collected episodes would give (episode ids `0, 1, ...`,
    /// steps numbered from 0).
    pub fn from_collected(episodes: &[Vec<crate::rl::continuous::collect::ContinuousStep>]) -> ContinuousDataset {
        ContinuousDataset {
            observation_dim: episodes[0][0].state.len(),
            action_dim: episodes[0][0].action.len(),
            episodes: episodes
                .iter()
                .enumerate()
                .map(|(e, steps)| Episode {
                    id: e.to_string(),
                    steps: steps
                        .iter()
                        .enumerate()
                        .map(|(t, s)| ContinuousStep {
                            step: Some(t as i64),
                            state: s.state.clone(),
                            action: s.action.clone(),
                            reward: f64::from(s.reward),
                            next_state: s.next_state.clone(),
                            terminal: s.terminal,
                            timeout: s.timeout,
                        })
                        .collect(),
                })
                .collect(),
            dropped_rows: 0,
        }
    }

    pub fn transitions(&self) -> usize {
        self.episodes.iter().map(|e| e.steps.len()).sum()
    }
}

/// Fixed dimensions, learned from the first row.
#[derive(Debug)]
struct Builder {
    dims: Option<(usize, usize)>,
    limits: DatasetLimits,
    grouper: EpisodeGrouper<ContinuousStep>,
}

impl Builder {
    fn new(limits: &DatasetLimits) -> Builder {
        Builder {
            dims: None,
            limits: *limits,
            grouper: EpisodeGrouper::default(),
        }
    }

    fn push(&mut self, row: usize, episode: String, s: ContinuousStep) -> Result<(), DatasetError> {
        if self.dims.is_none() {
            let l = &self.limits;
            l.check_observation_dim(s.state.len())
                .map_err(|e| too_large(row, "state", e))?;
            l.check_action_dim(s.action.len())
                .map_err(|e| too_large(row, "action", e))?;
        }
        let (od, ad) = *self.dims.get_or_insert((s.state.len(), s.action.len()));
        for (field, len, want) in [
            ("state", s.state.len(), od),
            ("next_state", s.next_state.len(), od),
            ("action", s.action.len(), ad),
        ] {
            if len != want {
                return Err(err(
                    row,
                    field,
                    format!("expected {want} numbers (as in the first row), got {len}"),
                ));
            }
        }
        if od == 0 || ad == 0 {
            return Err(err(row, if od == 0 { "state" } else { "action" }, "must not be empty"));
        }
        self.grouper.push(row, episode, s)
    }

    fn finish(self) -> Result<ContinuousDataset, DatasetError> {
        let (od, ad) = match self.dims {
            Some(d) if !self.grouper.episodes.is_empty() => d,
            _ => {
                return Err(DatasetError {
                    kind: DatasetErrorKind::Empty,
                    ..err(0, "body", "no rows: the dataset is empty")
                })
            }
        };
        Ok(ContinuousDataset {
            observation_dim: od,
            action_dim: ad,
            episodes: self.grouper.episodes,
            dropped_rows: 0,
        })
    }
}

fn vector(obj: &serde_json::Map<String, Value>, row: usize, field: &str) -> Result<Vec<f32>, DatasetError> {
    match obj.get(field) {
        Some(Value::Array(a)) => a
            .iter()
            .enumerate()
            .map(|(i, v)| match v.as_f64() {
                Some(x) if x.is_finite() && (x as f32).is_finite() => Ok(x as f32),
                _ => Err(err(
                    row,
                    &format!("{field}[{i}]"),
                    format!("expected a finite number, got {v}"),
                )),
            })
            .collect(),
        Some(v) => Err(err(
            row,
            field,
            format!("expected an array of numbers, got {}", json_kind(v)),
        )),
        None => Err(err(row, field, "missing")),
    }
}

/// Does this first JSONL line hold a vector state (a continuous dataset)?
pub fn is_continuous_row(line: &str) -> bool {
    let cleaned = super::problem::non_finite_literals_to_null(line);
    serde_json::from_str::<Value>(&cleaned).is_ok_and(|v| v.get("state").is_some_and(Value::is_array))
}

/// Parse JSON lines with vector `state`, `action`, `next_state`.
pub fn parse_jsonl(reader: impl BufRead, limits: &DatasetLimits) -> Result<ContinuousDataset, DatasetError> {
    let mut b = Builder::new(limits);
    for (i, line) in reader.lines().enumerate() {
        let row = i + 1;
        let line = line.map_err(|e| malformed(row, "body", format!("cannot read: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        let cleaned = super::problem::non_finite_literals_to_null(&line);
        let obj = &json_row::parse_object(&cleaned, row)?;
        json_row::only_known_keys(obj, row, FIELDS)?;
        let (episode, step, reward) = (json_episode(obj, row)?, json_step(obj, row)?, json_reward(obj, row)?);
        let s = ContinuousStep {
            step,
            state: vector(obj, row, "state")?,
            action: vector(obj, row, "action")?,
            reward,
            next_state: vector(obj, row, "next_state")?,
            terminal: bool_field(obj, row, "terminal", true)?,
            timeout: bool_field(obj, row, "timeout", false)?,
        };
        b.push(row, episode, s)?;
    }
    b.finish()
}

/// Parse CSV with `episode`, optional `step`, `state_0..`, `action_0..`, `reward`,
/// `next_state_0..`, `terminal`, optional `timeout` columns.
pub fn parse_csv(reader: impl Read, limits: &DatasetLimits) -> Result<ContinuousDataset, DatasetError> {
    let mut rdr = csv::ReaderBuilder::new().flexible(false).from_reader(reader);
    let cols = csv_columns(&mut rdr, &is_csv_column, CSV_COLUMNS)?;
    let indexed = |prefix: &str| -> Vec<usize> {
        (0..)
            .map_while(|i| cols.get(&format!("{prefix}_{i}")).copied())
            .collect()
    };
    let (state, action, next) = (indexed("state"), indexed("action"), indexed("next_state"));
    for (prefix, c) in [("state", &state), ("action", &action), ("next_state", &next)] {
        // A vector column past a gap (`state_2` without `state_1`) would be silently dropped.
        if let Some(name) = cols
            .keys()
            .find(|k| vector_index(k, prefix).is_some_and(|i| i >= c.len()))
        {
            return Err(err(
                0,
                name,
                format!(
                    "`{name}` without `{prefix}_{}`: vector columns are numbered from 0 without gaps",
                    c.len()
                ),
            ));
        }
    }
    limits
        .check_observation_dim(state.len())
        .map_err(|e| too_large(0, "state_0", e))?;
    limits
        .check_action_dim(action.len())
        .map_err(|e| too_large(0, "action_0", e))?;
    for (name, c) in [("state_0", &state), ("action_0", &action), ("next_state_0", &next)] {
        if c.is_empty() {
            return Err(err(0, name, "missing column in the header"));
        }
    }
    for required in ["episode", "reward", "terminal"] {
        if !cols.contains_key(required) {
            return Err(err(0, required, "missing column in the header"));
        }
    }
    let mut b = Builder::new(limits);
    for (i, rec) in rdr.records().enumerate() {
        let row = i + 1;
        let rec = rec.map_err(|e| malformed(row, "row", format!("malformed CSV: {e}")))?;
        let cell = |f: &str| {
            cols.get(f)
                .and_then(|&i| rec.get(i))
                .map(str::trim)
                .filter(|s| !s.is_empty())
        };
        let number = |f: &str, i: usize| -> Result<f64, DatasetError> {
            let t = rec.get(i).map(str::trim).unwrap_or("");
            t.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && (*x as f32).is_finite())
                .ok_or_else(|| err(row, f, format!("expected a finite number, got '{t}'")))
        };
        let vec_of = |prefix: &str, c: &[usize]| -> Result<Vec<f32>, DatasetError> {
            c.iter()
                .enumerate()
                .map(|(k, &i)| number(&format!("{prefix}_{k}"), i).map(|x| x as f32))
                .collect()
        };
        let boolean = |f: &str, required: bool| csv_bool(cell(f), row, f, required);
        let episode = cell("episode")
            .ok_or_else(|| err(row, "episode", "missing"))?
            .to_string();
        let step = csv_step(cell("step"), row)?;
        let s = ContinuousStep {
            step,
            state: vec_of("state", &state)?,
            action: vec_of("action", &action)?,
            reward: number("reward", cols["reward"])?,
            next_state: vec_of("next_state", &next)?,
            terminal: boolean("terminal", true)?,
            timeout: boolean("timeout", false)?,
        };
        b.push(row, episode, s)?;
    }
    b.finish()
}

/// The columns of a continuous CSV, for messages.
const CSV_COLUMNS: &str = "episode, step, state_0.., action_0.., reward, next_state_0.., terminal, timeout";

/// `k` if `name` is `{prefix}_{k}`.
fn vector_index(name: &str, prefix: &str) -> Option<usize> {
    let k = name.strip_prefix(prefix)?.strip_prefix('_')?;
    (k.bytes().all(|b| b.is_ascii_digit()) && !k.is_empty() && (k == "0" || !k.starts_with('0')))
        .then(|| k.parse().ok())
        .flatten()
}

fn is_csv_column(name: &str) -> bool {
    ["episode", "step", "reward", "terminal", "timeout"].contains(&name)
        || ["state", "action", "next_state"]
            .iter()
            .any(|p| vector_index(name, p).is_some())
}

/// A parsed `.npy` array: shape and values as f64 (bools as 0 / 1).
struct Npy {
    shape: Vec<usize>,
    values: Vec<f64>,
}

fn parse_npy(name: &str, bytes: &[u8]) -> Result<Npy, DatasetError> {
    let bad = |m: String| err(0, name, m);
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy array".into()));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated header".into()))?;
    if header.contains("'fortran_order': True") {
        return Err(bad("Fortran-ordered arrays are not supported; save with C order".into()));
    }
    let descr = header
        .split("'descr':")
        .nth(1)
        .and_then(|r| r.split('\'').nth(1))
        .ok_or_else(|| bad("no dtype in the header".into()))?;
    let shape_text = header
        .split("'shape':")
        .nth(1)
        .and_then(|r| r.split('(').nth(1))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| bad("no shape in the header".into()))?;
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<usize>().map_err(|_| bad(format!("bad shape ({shape_text})"))))
        .collect::<Result<_, _>>()?;
    // The header's shape is only a claim: it must fit the bytes that follow before anything
    // is sized by it.
    let n = shape
        .iter()
        .try_fold(1usize, |n, d| n.checked_mul(*d))
        .ok_or_else(|| bad(format!("shape {shape:?} is too large")))?;
    let data = &bytes[start + header_len..];
    let width = match descr {
        "<f4" | "<i4" | "<u4" => 4,
        "<f8" | "<i8" | "<u8" => 8,
        "|b1" | "|u1" | "|i1" => 1,
        other => {
            return Err(bad(format!(
                "unsupported dtype {other} (use float32, float64, int or bool)"
            )))
        }
    };
    if n.checked_mul(width).is_none_or(|b| data.len() < b) {
        return Err(bad(format!("data is shorter than shape {shape:?}")));
    }
    let values = (0..n)
        .map(|i| {
            let b = &data[i * width..(i + 1) * width];
            match descr {
                "<f4" => f64::from(f32::from_le_bytes(b.try_into().unwrap_or_default())),
                "<f8" => f64::from_le_bytes(b.try_into().unwrap_or_default()),
                "<i4" => f64::from(i32::from_le_bytes(b.try_into().unwrap_or_default())),
                "<u4" => f64::from(u32::from_le_bytes(b.try_into().unwrap_or_default())),
                "<i8" => i64::from_le_bytes(b.try_into().unwrap_or_default()) as f64,
                "<u8" => u64::from_le_bytes(b.try_into().unwrap_or_default()) as f64,
                "|i1" => f64::from(b[0] as i8),
                _ => f64::from(b[0]),
            }
        })
        .collect();
    Ok(Npy { shape, values })
}

/// The arrays of a D4RL-style `.npz` that the service reads (any others, such as D4RL's
/// `infos/*`, are ignored).
pub const NPZ_KEYS: &str = "observations, actions, rewards, terminals, and optionally next_observations and timeouts";

/// Parse a D4RL-style `.npz`, compressed (`np.savez_compressed`) or not (`np.savez`), float32
/// or float64, flags as bool, float or int. Episodes end at each terminal or timeout (rows after
/// the last end form a final open episode). Without `timeouts` there are none. Without
/// `next_observations` (D4RL's raw `env.get_dataset()`), a row's next observation is the next
/// row's, within its episode; a terminal row keeps its own (nothing bootstraps from it); a row
/// cut by a timeout or by the end of the file has none in the data and is dropped (counted in
/// [`ContinuousDataset::dropped_rows`]; the row before a dropped timeout row ends its episode
/// by timeout in its place).
pub fn parse_npz(reader: impl Read + Seek, limits: &DatasetLimits) -> Result<ContinuousDataset, DatasetError> {
    let mut zip = zip::ZipArchive::new(reader)
        .map_err(|e| malformed(0, "body", format!("not a readable .npz (zip) archive: {e}")))?;
    let mut read = |key: &str| -> Result<Option<Npy>, DatasetError> {
        let mut f = match zip.by_name(&format!("{key}.npy")) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(malformed(0, key, format!("cannot open {key}.npy in the archive: {e}"))),
        };
        let mut bytes = Vec::new();
        f.read_to_end(&mut bytes)
            .map_err(|e| malformed(0, key, format!("cannot read {key}.npy from the archive: {e}")))?;
        parse_npy(key, &bytes).map(Some)
    };
    let mut required = |key: &str| -> Result<Npy, DatasetError> {
        read(key)?.ok_or_else(|| err(0, key, format!("missing array {key}.npy (the arrays: {NPZ_KEYS})")))
    };
    let obs = required("observations")?;
    let act = required("actions")?;
    let rew = required("rewards")?;
    let term = required("terminals")?;
    let next = read("next_observations")?;
    let tout = read("timeouts")?;
    let n = *obs.shape.first().unwrap_or(&0);
    let width = |a: &Npy, key: &str| -> Result<usize, DatasetError> {
        match a.shape.as_slice() {
            [m] if *m == n => Ok(1),
            [m, d] if *m == n && *d > 0 => Ok(*d),
            s => Err(err(0, key, format!("shape {s:?} does not match {n} rows"))),
        }
    };
    let (od, ad) = (width(&obs, "observations")?, width(&act, "actions")?);
    limits
        .check_observation_dim(od)
        .map_err(|e| too_large(0, "observations", e))?;
    limits.check_action_dim(ad).map_err(|e| too_large(0, "actions", e))?;
    if let Some(next) = &next {
        if width(next, "next_observations")? != od {
            return Err(err(
                0,
                "next_observations",
                format!("expected {od} columns like observations"),
            ));
        }
    }
    for (a, key) in [
        (Some(&rew), "rewards"),
        (Some(&term), "terminals"),
        (tout.as_ref(), "timeouts"),
    ] {
        if let Some(a) = a {
            if a.shape != [n] {
                return Err(err(0, key, format!("shape {:?} is not ({n},)", a.shape)));
            }
        }
    }
    let finite = |a: &Npy, key: &str, w: usize, i: usize| -> Result<Vec<f32>, DatasetError> {
        a.values[i * w..(i + 1) * w]
            .iter()
            .enumerate()
            .map(|(k, x)| {
                if x.is_finite() && (*x as f32).is_finite() {
                    Ok(*x as f32)
                } else {
                    Err(err(
                        i + 1,
                        &format!("{key}[{i}][{k}]"),
                        format!("not a finite number ({x})"),
                    ))
                }
            })
            .collect()
    };
    let timeout_at = |i: usize| tout.as_ref().is_some_and(|t| t.values[i] != 0.0);
    let mut b = Builder::new(limits);
    let (mut episode, mut dropped) = (0usize, 0usize);
    let mut held: Option<(usize, ContinuousStep)> = None;
    for i in 0..n {
        if !rew.values[i].is_finite() {
            return Err(err(
                i + 1,
                &format!("rewards[{i}]"),
                format!("not a finite number ({})", rew.values[i]),
            ));
        }
        let (terminal, timeout) = (term.values[i] != 0.0, timeout_at(i));
        let ends = terminal || timeout;
        let state = finite(&obs, "observations", od, i)?;
        let next_state = match &next {
            Some(next) => Some(finite(next, "next_observations", od, i)?),
            None if terminal => Some(state.clone()),
            None if !ends && i + 1 < n => Some(finite(&obs, "observations", od, i + 1)?),
            None => None,
        };
        // A row is pushed once the next is known, so that a dropped timeout row can end its
        // episode on the row before.
        match next_state {
            Some(next_state) => {
                if let Some((row, s)) = held.take() {
                    b.push(row, episode.to_string(), s)?;
                }
                held = Some((
                    i + 1,
                    ContinuousStep {
                        step: None,
                        state,
                        action: finite(&act, "actions", ad, i)?,
                        reward: rew.values[i],
                        next_state,
                        terminal,
                        timeout,
                    },
                ));
            }
            None => {
                dropped += 1;
                if let (Some((_, s)), true) = (held.as_mut(), ends) {
                    s.timeout = true;
                }
            }
        }
        if ends {
            if let Some((row, s)) = held.take() {
                b.push(row, episode.to_string(), s)?;
            }
            episode += 1;
        }
    }
    if let Some((row, s)) = held.take() {
        b.push(row, episode.to_string(), s)?;
    }
    let mut dataset = b.finish()?;
    dataset.dropped_rows = dropped;
    Ok(dataset)
}
