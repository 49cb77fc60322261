//! The Figure 3 driver: resumable, deterministic, and its summary agrees with its rows.

use std::collections::BTreeMap;
use std::path::Path;

use bopah::bench::random_mdp::{run, RandomMdpBench};
use bopah::rl::envs::random_mdp::Protocol;

fn config(out: &Path) -> RandomMdpBench {
    RandomMdpBench {
        seeds: 0..2,
        zetas: vec![0.9],
        trajectories: vec![10, 20],
        protocol: Protocol::Bopah,
        algorithms: vec!["basic-rl".into(), "spibb".into()],
        out: out.to_path_buf(),
        horizon: 50,
        progress: false,
    }
}

type Rows = BTreeMap<(String, String, String, String, String), String>;

/// Rows keyed by (seed, zeta, n, algorithm, hyperparameter) -> normalised score (the seconds
/// column is a measurement and left out).
fn rows(path: &Path) -> Rows {
    let mut rdr = csv::Reader::from_path(path).unwrap();
    let h = rdr.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|x| x == name).unwrap();
    rdr.records()
        .map(|r| {
            let r = r.unwrap();
            let key = (
                r[col("seed")].to_string(),
                r[col("zeta")].to_string(),
                r[col("n")].to_string(),
                r[col("algorithm")].to_string(),
                r[col("hyperparameter")].to_string(),
            );
            (key, r[col("normalised")].to_string())
        })
        .collect()
}

#[test]
fn random_mdp_bench_resumes_from_a_torn_file_and_gives_the_same_rows() {
    let dir = std::env::temp_dir().join(format!("bopah-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = config(&dir);
    // 2 seeds x 1 zeta x 2 sizes x (1 BasicRL + 7 SPIBB thresholds).
    assert_eq!(run(&cfg).unwrap(), 32);
    let runs = dir.join("runs.csv");
    let first = rows(&runs);
    assert_eq!(first.len(), 32);
    assert_eq!(run(&cfg).unwrap(), 0, "a rerun must skip finished rows");

    // Simulate a kill: drop the last 5 rows and leave half a line behind.
    let text = std::fs::read_to_string(&runs).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let kept = lines[..lines.len() - 5].join("\n");
    std::fs::write(&runs, format!("{kept}\n1,0.9,20,spib")).unwrap();
    assert_eq!(run(&cfg).unwrap(), 5);
    assert_eq!(
        rows(&runs),
        first,
        "the resumed rows must equal the first run's (same seeds)"
    );

    // The summary's mean is the mean of the rows' scores.
    let mut rdr = csv::Reader::from_path(dir.join("summary.csv")).unwrap();
    let h = rdr.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|x| x == name).unwrap();
    let mut cells = 0;
    for r in rdr.records() {
        let r = r.unwrap();
        cells += 1;
        let scores: Vec<f64> = first
            .iter()
            .filter(|(k, _)| k.2 == r[col("n")] && k.3 == r[col("algorithm")] && k.4 == r[col("hyperparameter")])
            .map(|(_, v)| v.parse().unwrap())
            .collect();
        assert_eq!(scores.len(), 2);
        let mean: f64 = scores.iter().sum::<f64>() / 2.0;
        let got: f64 = r[col("mean")].parse().unwrap();
        assert!((got - mean).abs() < 1e-12);
        let worst = scores.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!((r[col("cvar_1")].parse::<f64>().unwrap() - worst).abs() < 1e-12);
    }
    assert_eq!(cells, 16);
    assert!(dir.join("figure3.svg").exists() && dir.join("figure3.png").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
