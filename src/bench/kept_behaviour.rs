//! The behaviour data of a protocol's output folder, kept between sittings (`bench pendulum`,
//! `bench mujoco`, `bench alpha-sweep-continuous`): `behaviour.npz`, the episodes every run
//! trains on, and `behaviour.json`, what made it (task, SAC steps, episodes, seed 0), its
//! sha256 and SAC's returns and training curve. A sitting with the same settings reads them
//! instead of training SAC again (5x10^5 steps on MuJoCo: 6-10 minutes), provided the file still
//! has the recorded sha256; otherwise it trains, writes both, and says so. SAC is seeded, so
//! training again writes the same file; the kept runs check the sha256 all the same.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::behaviour_data::{read_npz_episodes, sha256_of, write_episodes};
use crate::rl::continuous::behaviour_data::BehaviourData;

/// The file names in the output folder.
pub const DATA_FILE: &str = "behaviour.npz";
pub const RECORD_FILE: &str = "behaviour.json";

/// `behaviour.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Record {
    /// What made the data: the task, SAC's steps, the episodes and the seed.
    settings: String,
    sha256: String,
    transitions: usize,
    return_mean: f64,
    return_std: f64,
    mean_action_return: (f64, f64),
    training_returns: Vec<f64>,
}

/// The behaviour data of a sitting, and where it came from.
#[derive(Debug, Clone)]
pub struct Behaviour {
    pub data: BehaviourData,
    /// Of `behaviour.npz`.
    pub sha256: String,
    /// Read from the folder rather than trained in this sitting.
    pub kept: bool,
}

/// `dir/behaviour.json`.
fn read_record(dir: &Path) -> Result<Record> {
    let path = dir.join(RECORD_FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("reading {}", path.display()))
}

/// The sha256 of the behaviour data that `dir/behaviour.json` records.
pub fn recorded_sha256(dir: &Path) -> Result<String> {
    Ok(read_record(dir)?.sha256)
}

/// The settings string a kept behaviour is matched on.
pub fn behaviour_settings(task: &str, behaviour_steps: usize, episodes: usize) -> String {
    format!("{task} behaviour_steps {behaviour_steps} episodes {episodes} seed 0")
}

/// The behaviour kept in `dir` under `settings`, if its record matches and its data file has
/// the recorded sha256.
fn kept(dir: &Path, settings: &str) -> Option<Behaviour> {
    let record = read_record(dir).ok()?;
    if record.settings != settings || sha256_of(&dir.join(DATA_FILE)).ok()? != record.sha256 {
        return None;
    }
    let episodes = read_npz_episodes(&dir.join(DATA_FILE)).ok()?;
    (episodes.iter().map(Vec::len).sum::<usize>() == record.transitions).then_some(Behaviour {
        data: BehaviourData {
            episodes,
            return_mean: record.return_mean,
            return_std: record.return_std,
            mean_action_return: record.mean_action_return,
            training_returns: record.training_returns,
        },
        sha256: record.sha256,
        kept: true,
    })
}

/// The behaviour kept in `dir` under `settings`, or `train()`'s, written to `dir` for the next
/// sitting.
pub fn kept_or_trained(dir: &Path, settings: &str, train: impl FnOnce() -> Result<BehaviourData>) -> Result<Behaviour> {
    if let Some(b) = kept(dir, settings) {
        return Ok(b);
    }
    let data = train()?;
    let sha256 = write_episodes(&dir.join(DATA_FILE), &data.episodes)?;
    let record = Record {
        settings: settings.to_string(),
        sha256: sha256.clone(),
        transitions: data.episodes.iter().map(Vec::len).sum(),
        return_mean: data.return_mean,
        return_std: data.return_std,
        mean_action_return: data.mean_action_return,
        training_returns: data.training_returns.clone(),
    };
    let path = dir.join(RECORD_FILE);
    let text = serde_json::to_string_pretty(&record)? + "\n";
    crate::store::files::write_atomically(&path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(Behaviour {
        data,
        sha256,
        kept: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::continuous::behaviour_data::behaviour_episodes;
    use crate::rl::envs::pendulum::PendulumVersion;

    #[test]
    fn a_second_sitting_reads_the_kept_behaviour_and_a_changed_file_or_setting_trains_again() {
        let dir = tempfile::tempdir().unwrap();
        let settings = behaviour_settings("pendulum-v1", 300, 4);
        let trained = || Ok(behaviour_episodes(PendulumVersion::V1, 300, 4, 0));
        let first = kept_or_trained(dir.path(), &settings, trained).unwrap();
        assert!(!first.kept);
        // The second sitting trains nothing and gets the episodes, returns and curve as they were.
        let second = kept_or_trained(dir.path(), &settings, || panic!("trained again")).unwrap();
        assert!(second.kept);
        assert_eq!(second.data.episodes, first.data.episodes);
        assert_eq!(second.sha256, first.sha256);
        assert_eq!(
            (
                second.data.return_mean,
                second.data.return_std,
                second.data.mean_action_return
            ),
            (
                first.data.return_mean,
                first.data.return_std,
                first.data.mean_action_return
            )
        );
        assert_eq!(second.data.training_returns, first.data.training_returns);
        // Other settings: trained again (and that record replaces the first).
        let other = behaviour_settings("pendulum-v1", 300, 5);
        let third = kept_or_trained(dir.path(), &other, || {
            Ok(behaviour_episodes(PendulumVersion::V1, 300, 5, 0))
        })
        .unwrap();
        assert!(!third.kept);
        assert_eq!(third.data.episodes.len(), 5);
        // A data file that no longer has the recorded sha256: trained again, the same file.
        let mut bytes = std::fs::read(dir.path().join(DATA_FILE)).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(dir.path().join(DATA_FILE), &bytes).unwrap();
        let fourth = kept_or_trained(dir.path(), &other, || {
            Ok(behaviour_episodes(PendulumVersion::V1, 300, 5, 0))
        })
        .unwrap();
        assert!(!fourth.kept);
        assert_eq!(fourth.sha256, third.sha256, "seeded: the same data again");
    }
}
