//! `protocol.json`: the whole protocol a folder of kept runs belongs to, so that a sitting that
//! runs only a share of it (`--seeds 2..5`, a subset of `--algorithms`) still summarises all
//! of it. It records the protocol's seeds and, for each label (an algorithm or a named
//! variant), the settings its runs ran with (the fingerprint a kept run must match). Each
//! sitting merges its own labels and seeds into the record and then summarises every label ×
//! seed of the merged record: its own runs, the kept runs of the rest that match their recorded
//! settings, and the others listed as missing.

use std::ops::Range;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// The file's name in a protocol's `--out` folder.
pub const FILE: &str = "protocol.json";

/// The seeds and the labels, with their runs' settings, of a protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolRecord {
    /// The seeds `first_seed..end_seed` (end exclusive).
    pub first_seed: u64,
    pub end_seed: u64,
    /// In the order of the summary's tables.
    pub labels: Vec<LabelSettings>,
}

/// One label and the settings its kept runs must have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelSettings {
    pub label: String,
    pub settings: String,
}

impl ProtocolRecord {
    /// A sitting's own share.
    pub fn new(seeds: Range<u64>, labels: Vec<LabelSettings>) -> Self {
        Self {
            first_seed: seeds.start,
            end_seed: seeds.end,
            labels,
        }
    }

    pub fn seeds(&self) -> Range<u64> {
        self.first_seed..self.end_seed
    }

    /// The record in `dir`, if any; a file that is not a record is an error naming it (it
    /// is not overwritten).
    pub fn read(dir: &Path) -> Result<Option<Self>> {
        let path = dir.join(FILE);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes)
                .map(Some)
                .with_context(|| format!("{} is not a protocol record", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
        }
    }

    /// Written whole (a killed sitting leaves the old record or the new one, not a torn file).
    pub fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(FILE);
        crate::store::files::write_atomically(&path, &serde_json::to_vec_pretty(self)?)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }

    /// `recorded` with `sitting` merged in: the union of the seeds, the recorded labels in their
    /// order with the sitting's settings where it has the label (a label run with other
    /// settings now is that label's protocol from now on), then the sitting's new labels.
    pub fn merged(recorded: Option<Self>, sitting: Self) -> Self {
        let Some(mut merged) = recorded else { return sitting };
        merged.first_seed = merged.first_seed.min(sitting.first_seed);
        merged.end_seed = merged.end_seed.max(sitting.end_seed);
        for own in sitting.labels {
            match merged.labels.iter_mut().find(|l| l.label == own.label) {
                Some(l) => l.settings = own.settings,
                None => merged.labels.push(own),
            }
        }
        merged
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn label(label: &str, settings: &str) -> LabelSettings {
        LabelSettings {
            label: label.into(),
            settings: settings.into(),
        }
    }

    #[test]
    fn a_share_merges_into_the_recorded_protocol() {
        let whole = ProtocolRecord::new(0..5, vec![label("ac-bopah", "A"), label("bcq", "B")]);
        // A share of the seeds and one label: the whole protocol stays, in its order.
        let share = ProtocolRecord::new(2..5, vec![label("bcq", "B")]);
        assert_eq!(ProtocolRecord::merged(Some(whole.clone()), share), whole);
        // More seeds, a new label, and a label run with other settings.
        let next = ProtocolRecord::new(3..7, vec![label("bear", "E"), label("ac-bopah", "A2")]);
        let merged = ProtocolRecord::merged(Some(whole.clone()), next.clone());
        assert_eq!(merged.seeds(), 0..7);
        assert_eq!(
            merged.labels,
            vec![label("ac-bopah", "A2"), label("bcq", "B"), label("bear", "E")]
        );
        // bcq keeps its recorded settings; no label that no sitting ran appears.
        assert_eq!(merged.labels[1], label("bcq", "B"));
        assert!(!merged.labels.iter().any(|l| l.label == "bc"));
        // Nothing recorded: the sitting is the protocol.
        assert_eq!(ProtocolRecord::merged(None, next.clone()), next);
    }

    #[test]
    fn a_record_reads_back_and_a_broken_one_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(ProtocolRecord::read(dir.path()).unwrap(), None);
        let r = ProtocolRecord::new(1..3, vec![label("bc", "S")]);
        r.write(dir.path()).unwrap();
        assert_eq!(ProtocolRecord::read(dir.path()).unwrap(), Some(r));
        std::fs::write(dir.path().join(FILE), b"{\"labels\": 3}").unwrap();
        let e = format!("{:#}", ProtocolRecord::read(dir.path()).unwrap_err());
        assert!(e.contains("protocol.json is not a protocol record"), "{e}");
    }
}
