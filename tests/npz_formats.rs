//! NPZ files as numpy writes them (`tests/fixtures/npz/make.py` wrote every file here with numpy
//! itself): compressed and not, float32 and float64, flags as bool, float and int, D4RL's
//! `qlearning_dataset` (no `timeouts`) and raw `get_dataset()` (no `next_observations`), each
//! read into exactly the episodes its `.expected.json` lists (computed in Python from the
//! arrays); and damaged files, each refused for what it is.

use std::path::PathBuf;

use bopah::data::continuous::ContinuousDataset;
use bopah::data::dataset::{DatasetError, DatasetErrorKind, Dimensions};
use bopah::data::limits::DatasetLimits;
use bopah::data::upload::{parse_upload, UploadFormat, UploadedDataset};
use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/npz")
        .join(name)
}

fn read(name: &str) -> Result<ContinuousDataset, DatasetError> {
    let file = std::fs::File::open(fixture(&format!("{name}.npz"))).unwrap();
    match parse_upload(
        file,
        UploadFormat::Npz,
        Dimensions::default(),
        &DatasetLimits::default(),
    )? {
        UploadedDataset::Continuous(d) => Ok(d),
        UploadedDataset::Tabular(_) => panic!("{name}: read as tabular"),
    }
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn every_variant_numpy_writes_reads_into_the_expected_episodes() {
    for name in [
        "compressed_float32",
        "plain_float64",
        "qlearning_dataset",
        "get_dataset",
    ] {
        let expected: Value =
            serde_json::from_str(&std::fs::read_to_string(fixture(&format!("{name}.expected.json"))).unwrap()).unwrap();
        let d = read(name).unwrap_or_else(|e| panic!("{name}: {e:?}"));
        let want = expected["episodes"].as_array().unwrap();
        assert_eq!(d.episodes.len(), want.len(), "{name}: episodes");
        assert_eq!(
            d.dropped_rows as u64,
            expected["dropped_rows"].as_u64().unwrap(),
            "{name}"
        );
        assert_eq!((d.observation_dim, d.action_dim), (3, 2), "{name}");
        for (e, (got, want)) in d.episodes.iter().zip(want).enumerate() {
            let want = want.as_array().unwrap();
            assert_eq!(got.steps.len(), want.len(), "{name}: episode {e}");
            for (t, (s, w)) in got.steps.iter().zip(want).enumerate() {
                let at = format!("{name}: episode {e} step {t}");
                assert_eq!(s.state, floats(&w["state"]), "{at}: state");
                assert_eq!(s.action, floats(&w["action"]), "{at}: action");
                assert_eq!(s.next_state, floats(&w["next_state"]), "{at}: next_state");
                assert_eq!(s.reward, w["reward"].as_f64().unwrap(), "{at}: reward");
                assert_eq!(
                    (s.terminal, s.timeout),
                    (w["terminal"].as_bool().unwrap(), w["timeout"].as_bool().unwrap()),
                    "{at}: flags"
                );
            }
        }
    }
}

#[test]
fn damaged_files_are_refused_for_what_they_are() {
    let refusal = |name: &str| read(name).expect_err(name);
    let e = refusal("truncated");
    assert_eq!(e.kind, DatasetErrorKind::Malformed, "{e:?}");
    assert!(
        !e.message.contains("missing"),
        "a damaged zip is not a missing array: {e:?}"
    );
    let e = refusal("wrong_dtype");
    assert_eq!(e.field, "observations", "{e:?}");
    assert!(e.message.contains("dtype") && e.message.contains("<c8"), "{e:?}");
    let e = refusal("mismatched_lengths");
    assert_eq!(e.field, "rewards", "{e:?}");
    assert!(e.message.contains("(9,)"), "{e:?}");
    let e = refusal("nan_reward");
    assert_eq!((e.field.as_str(), e.row), ("rewards[5]", 6), "{e:?}");
}
