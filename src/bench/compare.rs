//! Kept runs of several protocol folders side by side (`bopah bench compare`): each entry is
//! one algorithm's finished runs in one folder (`bench pendulum`, `bench mujoco`, the sweeps),
//! under a label of its own, so that runs trained with other settings (another `--params`)
//! on the same behaviour data compare as Figure 2's protocol compares its own: both yardsticks
//! ([`super::yardsticks`]), a reference minus each entry paired by seed, and each seed's final
//! returns and alpha. The folders must hold the same behaviour data (the sha256 their
//! `behaviour.json` records).

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::continuous_protocol::{kept_runs, RunSummary};
use super::kept_behaviour::recorded_sha256;
use super::yardsticks::{self, YardstickTable};

/// `LABEL=DIR:ALGORITHM`: the runs of `ALGORITHM` (a protocol label such as `klac-alpha-1`)
/// kept in `DIR/runs`, shown as `LABEL`.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub label: String,
    pub dir: PathBuf,
    pub algorithm: String,
}

impl std::str::FromStr for Entry {
    type Err = String;

    fn from_str(text: &str) -> Result<Entry, String> {
        let bad = || format!("expected LABEL=DIR:ALGORITHM, got '{text}'");
        let (label, rest) = text.split_once('=').ok_or_else(bad)?;
        let (dir, algorithm) = rest.rsplit_once(':').ok_or_else(bad)?;
        if [label, dir, algorithm].iter().any(|p| p.trim().is_empty()) {
            return Err(bad());
        }
        Ok(Entry {
            label: label.trim().to_string(),
            dir: PathBuf::from(dir),
            algorithm: algorithm.trim().to_string(),
        })
    }
}

/// Why entries cannot be compared; [`CompareError::flag`] names the flag at fault.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error("no entry to compare")]
    NoEntries,
    #[error("'{0}' is not the label of any --run")]
    UnknownReference(String),
    #[error("the label '{0}' is given twice")]
    DuplicateLabel(String),
    #[error("{label}: {dir} holds other behaviour data (sha256 {theirs}) than {first} ({ours})")]
    OtherData {
        label: String,
        dir: String,
        theirs: String,
        first: String,
        ours: String,
    },
    #[error("{label}: no finished run of {algorithm} is kept in {runs}")]
    NoRuns {
        label: String,
        algorithm: String,
        runs: String,
    },
    #[error(transparent)]
    Read(#[from] anyhow::Error),
}

impl CompareError {
    /// The command-line flag whose value is at fault (none for a file that cannot be read).
    pub fn flag(&self) -> Option<&'static str> {
        match self {
            CompareError::UnknownReference(_) => Some("--reference"),
            CompareError::Read(_) => None,
            _ => Some("--run"),
        }
    }
}

/// One entry's runs, relabelled.
#[derive(Debug, Clone, Serialize)]
pub struct EntryRuns {
    pub label: String,
    pub dir: PathBuf,
    pub algorithm: String,
    pub runs: Vec<RunSummary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub behaviour_data_sha256: String,
    pub reference: String,
    pub entries: Vec<EntryRuns>,
    pub yardsticks: Vec<YardstickTable>,
}

/// The entries' kept runs under both yardsticks, `reference` (a label) minus each other
/// entry paired by seed.
pub fn compare(entries: &[Entry], reference: &str) -> Result<Comparison, CompareError> {
    let first = entries.first().ok_or(CompareError::NoEntries)?;
    if !entries.iter().any(|e| e.label == reference) {
        return Err(CompareError::UnknownReference(reference.to_string()));
    }
    if let Some((_, e)) = entries
        .iter()
        .enumerate()
        .find(|(i, e)| entries[..*i].iter().any(|o| o.label == e.label))
    {
        return Err(CompareError::DuplicateLabel(e.label.clone()));
    }
    let sha256 = recorded_sha256(&first.dir)?;
    let mut all = Vec::new();
    for e in entries {
        let theirs = recorded_sha256(&e.dir)?;
        if theirs != sha256 {
            return Err(CompareError::OtherData {
                label: e.label.clone(),
                dir: e.dir.display().to_string(),
                theirs,
                first: first.dir.display().to_string(),
                ours: sha256,
            });
        }
        let runs_dir = Path::new(&e.dir).join("runs");
        let runs: Vec<RunSummary> = kept_runs(&runs_dir, &e.algorithm)?
            .into_iter()
            .map(|r| RunSummary {
                algorithm: e.label.clone(),
                ..r
            })
            .collect();
        if runs.is_empty() {
            return Err(CompareError::NoRuns {
                label: e.label.clone(),
                algorithm: e.algorithm.clone(),
                runs: runs_dir.display().to_string(),
            });
        }
        all.push(EntryRuns {
            label: e.label.clone(),
            dir: e.dir.clone(),
            algorithm: e.algorithm.clone(),
            runs,
        });
    }
    let summaries: Vec<RunSummary> = all.iter().flat_map(|e| e.runs.iter().cloned()).collect();
    let labels: Vec<String> = all.iter().map(|e| e.label.clone()).collect();
    Ok(Comparison {
        behaviour_data_sha256: sha256,
        reference: reference.to_string(),
        yardsticks: yardsticks::tables(&summaries, &labels, reference),
        entries: all,
    })
}

fn number(v: Option<f64>) -> String {
    v.map_or_else(String::new, |v| format!("{v:.1}"))
}

/// The comparison as markdown: the entries, the yardstick tables, and each run's final
/// returns and alpha.
pub fn markdown(c: &Comparison) -> String {
    let mut out = format!(
        "Behaviour data sha256 `{}`.\n\n| label | folder | algorithm | seeds |\n| --- | --- | --- | --- |\n",
        c.behaviour_data_sha256
    );
    for e in &c.entries {
        let seeds: Vec<String> = e.runs.iter().map(|r| r.seed.to_string()).collect();
        out.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            e.label,
            e.dir.display(),
            e.algorithm,
            seeds.join(", ")
        ));
    }
    out.push('\n');
    out.push_str(&yardsticks::markdown(&c.yardsticks));
    out.push_str(
        "### Each run\n\n| label | seed | final, primary | final, mean action | mean xi |\n| --- | --- | --- | --- | --- |\n",
    );
    for e in &c.entries {
        for r in &e.runs {
            let last = r.evaluations.last();
            let xi = r.xi.as_ref().map(|xi| xi.iter().sum::<f64>() / xi.len().max(1) as f64);
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                e.label,
                r.seed,
                number(last.map(|l| l.mean_return)),
                number(last.map(|l| l.mean_action_return.unwrap_or(l.mean_return))),
                xi.map_or_else(String::new, |x| format!("{x:.2}")),
            ));
        }
    }
    out
}
