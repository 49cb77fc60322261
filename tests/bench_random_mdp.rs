//! The Figure 3 driver: resumable, deterministic, and its summary agrees with its rows; the
//! Figure 2 driver resumes run by run.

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

/// The Figure 2 driver keeps each finished run and, rerun with the same settings, loads it
/// instead of training again; other settings train again.
#[test]
fn the_pendulum_bench_resumes_run_by_run() {
    use bopah::bench::continuous_protocol::{run as pendulum, ContinuousBench};
    use bopah::rl::envs::pendulum::PendulumVersion;
    let dir = tempfile::tempdir().unwrap();
    let cfg = |steps: u64| ContinuousBench {
        task: bopah::bench::continuous_task::ContinuousTask::Pendulum(PendulumVersion::V1),
        episodes: 4,
        behaviour_steps: 200,
        algorithms: vec!["bc".into(), "ac-bopah".into()],
        seeds: 0..2,
        steps,
        eval_interval: 10,
        eval_episodes: 1,
        params: serde_json::json!({"hidden": 8, "heads": 2, "kl_hidden": 8, "batch_size": 8, "h_f": 5,
            "hypergradient_warmup": 5, "hypergradient_actions": 3, "hypergradient_trajectories": 1, "centres": 3}),
        variants: Vec::new(),
        jobs: 2,
        out: dir.path().to_path_buf(),
        kept_only: false,
    };
    let first = pendulum(&cfg(20)).unwrap();
    let record = dir.path().join("runs/bc-seed1.json");
    let mut kept: serde_json::Value = serde_json::from_slice(&std::fs::read(&record).unwrap()).unwrap();
    assert_eq!(kept["summary"]["final_return"], first["runs"][1]["final_return"]);
    assert!(dir.path().join("runs/ac-bopah-seed0.json").exists());
    assert!(dir.path().join("alpha_heat_map.svg").exists());
    let plot = std::fs::read_to_string(dir.path().join("learning_curves.svg")).unwrap();
    assert!(plot.contains("over 2 seeds") && !plot.contains("of 2 seeds)"));
    // A marked record is loaded, not retrained: the marker reaches results.json.
    kept["summary"]["final_return"] = serde_json::json!(12345.0);
    std::fs::write(&record, serde_json::to_vec(&kept).unwrap()).unwrap();
    let again = pendulum(&cfg(20)).unwrap();
    assert_eq!(again["runs"][1]["final_return"], 12345.0);
    assert_eq!(again["runs"][2], first["runs"][2], "ac-bopah seed 0 loaded unchanged");
    // Other settings (more steps) train again.
    let longer = pendulum(&cfg(30)).unwrap();
    assert_ne!(longer["runs"][1]["final_return"], 12345.0);
    assert_eq!(longer["runs"][1]["evaluations"].as_array().unwrap().len(), 3);
    // Kept only: a missing run is listed, not trained; the kept ones are summarised as they are.
    std::fs::remove_file(dir.path().join("runs/bc-seed0.json")).unwrap();
    let summary_only = ContinuousBench {
        kept_only: true,
        ..cfg(30)
    };
    let partial = pendulum(&summary_only).unwrap();
    assert_eq!(partial["missing_runs"], serde_json::json!(["bc-seed0"]));
    assert_eq!(partial["runs"][0], longer["runs"][1], "bc seed 1 as kept");
    assert_eq!(partial["summary"][0]["seeds"], 1);
    // The summary's evaluation-averaged return, against the kept runs' evaluations.
    for (row, alg) in longer["summary"].as_array().unwrap().iter().zip(["bc", "ac-bopah"]) {
        let averages: Vec<f64> = longer["runs"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["algorithm"] == alg)
            .map(|r| {
                let e = r["evaluations"].as_array().unwrap();
                e.iter().map(|p| p["mean_return"].as_f64().unwrap()).sum::<f64>() / e.len() as f64
            })
            .collect();
        assert_eq!(averages.len(), 2);
        let mean = (averages[0] + averages[1]) / 2.0;
        let se = (averages[0] - averages[1]).abs() / 2.0;
        assert!((row["average_return_mean"].as_f64().unwrap() - mean).abs() < 1e-9);
        assert!((row["average_return_std_error"].as_f64().unwrap() - se).abs() < 1e-9);
    }
    let table = std::fs::read_to_string(dir.path().join("summary.md")).unwrap();
    assert!(
        table.contains("| bc | 1 of 2 |") && table.contains("| ac-bopah | 2 of 2 |"),
        "{table}"
    );
    // Both behaviour rows: the logged episodes' return and the mean action's, as in results.json.
    let by_mean = format!(
        "| behaviour, mean action (100 episodes) | | {:.0} ± {:.0} |",
        partial["behaviour_mean_action_return_mean"].as_f64().unwrap(),
        partial["behaviour_mean_action_return_std_error"].as_f64().unwrap()
    );
    let logged = format!(
        "| behaviour (the logged episodes, sampled actions) | | {:.0} |",
        partial["behaviour_return_mean"].as_f64().unwrap()
    );
    assert!(table.contains(&by_mean) && table.contains(&logged), "{table}");
    assert!(!dir.path().join("runs/bc-seed0.json").exists(), "nothing trained");
    let plot = std::fs::read_to_string(dir.path().join("learning_curves.svg")).unwrap();
    assert!(plot.contains("the kept seeds of 2") && plot.contains("bc (1 of 2 seeds)"));
    assert!(
        !plot.contains("over 2 seeds"),
        "a partial summary does not claim every seed"
    );
    // Settings no record has: an error, not an empty summary.
    let none = pendulum(&ContinuousBench {
        kept_only: true,
        ..cfg(40)
    });
    assert!(none.unwrap_err().to_string().contains("no run is kept"));
    // A share of the seeds (`--seeds 1..2`, beside another process running seed 0) trains
    // seed 1 alone, to the same numbers as the whole protocol's seed 1.
    let share_dir = tempfile::tempdir().unwrap();
    let share = pendulum(&ContinuousBench {
        seeds: 1..2,
        out: share_dir.path().to_path_buf(),
        ..cfg(30)
    })
    .unwrap();
    let kept_runs: Vec<String> = std::fs::read_dir(share_dir.path().join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(kept_runs.len(), 2, "{kept_runs:?}");
    assert!(kept_runs.iter().all(|n| n.ends_with("-seed1.json")), "{kept_runs:?}");
    assert_eq!(
        (share["seeds"].as_u64(), share["first_seed"].as_u64()),
        (Some(1), Some(1))
    );
    for (i, alg) in ["bc", "ac-bopah"].iter().enumerate() {
        let whole = &longer["runs"][2 * i + 1];
        assert_eq!(
            (whole["algorithm"].as_str(), whole["seed"].as_u64()),
            (Some(*alg), Some(1))
        );
        assert_eq!(share["runs"][i]["evaluations"], whole["evaluations"], "{alg} seed 1");
    }
    let plot = std::fs::read_to_string(share_dir.path().join("learning_curves.svg")).unwrap();
    assert!(plot.contains("over seeds 1..2"), "the title names the share");
}

/// A run a stopped sitting left unfinished resumes from its checkpoint in `runs/` and ends
/// with the uninterrupted run's numbers; a checkpoint noted with other settings is ignored.
#[test]
fn an_unfinished_pendulum_run_resumes_from_its_checkpoint() {
    use bopah::bench::continuous_protocol::{
        checkpoint_paths, job_spec, run as pendulum, run_settings, ContinuousBench,
    };
    use bopah::data::continuous::ContinuousDataset;
    use bopah::rl::continuous::behaviour_data::behaviour_episodes;
    use bopah::rl::envs::pendulum::PendulumVersion;
    use bopah::training::continuous::{run_continuous_job, Checkpointing};
    use std::ops::ControlFlow;
    let cfg = |out: &std::path::Path| ContinuousBench {
        task: bopah::bench::continuous_task::ContinuousTask::Pendulum(PendulumVersion::V1),
        episodes: 4,
        behaviour_steps: 200,
        algorithms: vec!["ac-bopah".into()],
        seeds: 0..1,
        steps: 30,
        eval_interval: 10,
        eval_episodes: 1,
        params: serde_json::json!({"hidden": 8, "heads": 2, "kl_hidden": 8, "batch_size": 8, "h_f": 5,
            "hypergradient_warmup": 5, "hypergradient_actions": 3, "hypergradient_trajectories": 1, "centres": 3,
            "checkpoint_interval": 10}),
        variants: Vec::new(),
        jobs: 1,
        out: out.to_path_buf(),
        kept_only: false,
    };
    let whole_dir = tempfile::tempdir().unwrap();
    let whole = pendulum(&cfg(whole_dir.path())).unwrap();
    let runs = whole_dir.path().join("runs");
    let (ckpt, note) = checkpoint_paths(&runs, "ac-bopah", 0);
    assert!(!ckpt.exists() && !note.exists(), "a finished run leaves no checkpoint");
    assert!(whole["runs"][0].get("resumed_from").is_none());

    // A sitting stopped after step 12 leaves the step-10 checkpoint, as the bench writes it.
    let dir = tempfile::tempdir().unwrap();
    let c = cfg(dir.path());
    let episodes = behaviour_episodes(PendulumVersion::V1, c.behaviour_steps, c.episodes, 0).episodes;
    let data = ContinuousDataset::from_collected(&episodes);
    let spec = job_spec(&c, "ac-bopah", data.episodes.len()).unwrap();
    let mut kept = Vec::new();
    let mut sink = |step: u64, bytes: Vec<u8>| kept.push((step, bytes));
    let stopped = run_continuous_job(
        &data,
        &spec,
        0,
        &mut |p| {
            if p.step >= 12 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
        Checkpointing {
            resume: None,
            sink: Some(&mut sink),
            ..Default::default()
        },
    );
    assert!(stopped.is_err());
    assert_eq!(kept.len(), 1);
    let runs = dir.path().join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    let (ckpt, note) = checkpoint_paths(&runs, "ac-bopah", 0);
    std::fs::write(&ckpt, &kept[0].1).unwrap();
    let write_note = |settings: &str| {
        let n = serde_json::json!({"settings": settings, "step": 10, "seconds": 1000.0});
        std::fs::write(&note, serde_json::to_vec(&n).unwrap()).unwrap();
    };
    // Noted with other settings: trained from scratch, and still the same numbers.
    write_note("other data");
    let fresh = pendulum(&c).unwrap();
    assert!(fresh["runs"][0].get("resumed_from").is_none());
    assert_eq!(fresh["runs"][0]["evaluations"], whole["runs"][0]["evaluations"]);
    assert!(fresh["runs"][0]["seconds"].as_f64().unwrap() < 1000.0);
    assert!(!ckpt.exists() && !note.exists());

    std::fs::remove_file(runs.join("ac-bopah-seed0.json")).unwrap();
    std::fs::write(&ckpt, &kept[0].1).unwrap();
    write_note(&run_settings(&c, &spec));
    let resumed = pendulum(&c).unwrap();
    let (r, w) = (&resumed["runs"][0], &whole["runs"][0]);
    assert_eq!(r["resumed_from"], 10);
    assert_eq!(r["evaluations"], w["evaluations"], "true returns as uninterrupted");
    assert_eq!(r["xi"], w["xi"]);
    assert_eq!(r["hypergradient_steps"], w["hypergradient_steps"]);
    assert!(
        r["seconds"].as_f64().unwrap() >= 1000.0,
        "earlier sittings' seconds counted"
    );
    assert!(
        !ckpt.exists() && !note.exists(),
        "the checkpoint goes once the run is kept"
    );
}

/// The continuous alpha sweep: one frozen-alpha run per alpha and seed through the Pendulum
/// protocol; alpha never moves, the valid critic trains, and the sweep's table holds each
/// alpha's runs as the protocol kept them.
#[test]
fn the_continuous_alpha_sweep_freezes_alpha_and_summarises_its_kept_runs() {
    use bopah::bench::alpha_sweep_continuous::{label, run as sweep};
    use bopah::bench::continuous_protocol::{ContinuousBench, RunSummary};
    use bopah::rl::envs::pendulum::PendulumVersion;
    let dir = tempfile::tempdir().unwrap();
    let protocol = ContinuousBench {
        task: bopah::bench::continuous_task::ContinuousTask::Pendulum(PendulumVersion::V1),
        episodes: 4,
        behaviour_steps: 200,
        algorithms: Vec::new(),
        seeds: 0..2,
        steps: 20,
        eval_interval: 10,
        eval_episodes: 2,
        params: serde_json::json!({"hidden": 8, "heads": 2, "kl_hidden": 8, "batch_size": 8,
            "hypergradient_actions": 3, "hypergradient_trajectories": 1}),
        variants: Vec::new(),
        jobs: 2,
        out: dir.path().to_path_buf(),
        kept_only: false,
    };
    let alphas = [0.5, 20.0];
    let out = sweep(&protocol, &alphas).unwrap();
    let runs: Vec<RunSummary> = serde_json::from_value(out["protocol"]["runs"].clone()).unwrap();
    assert_eq!(runs.len(), 4);
    for r in &runs {
        let alpha = if r.algorithm == label(0.5) { 0.5 } else { 20.0 };
        let xi = r.xi.as_ref().unwrap();
        // exp(ln alpha), never ascended.
        assert!(
            xi.len() == 1 && (xi[0] - alpha).abs() < 1e-12 * alpha,
            "{}: {xi:?}",
            r.algorithm
        );
        assert_eq!(r.hypergradient_steps, 0);
        let g = r.final_hypergradient.as_ref().expect("the final hypergradient");
        assert!(g.len() == 1 && g[0].is_finite());
        assert!(
            r.final_critic_estimate.is_some_and(f64::is_finite),
            "the valid critic trained"
        );
        assert!(r.final_best_of_n_return.is_some() && r.final_mean_action_return.is_some());
    }
    // Each point is the mean over that alpha's two seeds.
    for (i, &a) in alphas.iter().enumerate() {
        let of: Vec<&RunSummary> = runs.iter().filter(|r| r.algorithm == label(a)).collect();
        let mean = of.iter().map(|r| r.final_best_of_n_return.unwrap()).sum::<f64>() / 2.0;
        let point = &out["points"][i];
        assert!((point["best_of_n_return"]["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
        let positive = of
            .iter()
            .filter(|r| r.final_hypergradient.as_ref().unwrap()[0] > 0.0)
            .count();
        assert_eq!(point["positive_hypergradients"], positive);
    }
    let md = std::fs::read_to_string(dir.path().join("sweep.md")).unwrap();
    assert!(md.contains("| 0.5 |") && md.contains("| 20 |"), "{md}");
    assert!(dir.path().join("sweep.svg").exists());
}

/// `bench compare`: one algorithm's kept runs from two protocol folders trained with other
/// settings on the same data, under both yardsticks, the reference minus the other paired by
/// seed (against the run records' own final returns); folders with other data, unknown
/// labels and missing runs are refused naming the flag.
#[test]
fn kept_runs_of_two_folders_compare_paired_by_seed() {
    use bopah::bench::compare::{compare, markdown, CompareError, Entry};
    use bopah::bench::continuous_protocol::{run as pendulum, ContinuousBench};
    use bopah::rl::envs::pendulum::PendulumVersion;
    let cfg = |out: &std::path::Path, hidden: usize, episodes: usize| ContinuousBench {
        task: bopah::bench::continuous_task::ContinuousTask::Pendulum(PendulumVersion::V1),
        episodes,
        behaviour_steps: 200,
        algorithms: vec!["bc".into()],
        seeds: 0..3,
        steps: 20,
        eval_interval: 10,
        eval_episodes: 1,
        params: serde_json::json!({"hidden": hidden, "batch_size": 8}),
        variants: Vec::new(),
        jobs: 1,
        out: out.to_path_buf(),
        kept_only: false,
    };
    let (a, b, other) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    pendulum(&cfg(a.path(), 8, 4)).unwrap();
    pendulum(&cfg(b.path(), 16, 4)).unwrap();
    // B keeps seeds 0 and 2 only: the pairs are the seeds both have.
    std::fs::remove_file(b.path().join("runs/bc-seed1.json")).unwrap();
    let entry = |label: &str, dir: &std::path::Path, alg: &str| -> Entry {
        format!("{label}={}:{alg}", dir.display()).parse().unwrap()
    };
    let entries = [entry("bc-8", a.path(), "bc"), entry("bc-16", b.path(), "bc")];
    let c = compare(&entries, "bc-16").unwrap();
    let finals = |dir: &std::path::Path, seed: u64| -> (f64, f64) {
        let path = dir.join(format!("runs/bc-seed{seed}.json"));
        let record: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
        let e = record["summary"]["evaluations"].as_array().unwrap();
        let last = e.last().unwrap()["mean_return"].as_f64().unwrap();
        let average = e.iter().map(|p| p["mean_return"].as_f64().unwrap()).sum::<f64>() / e.len() as f64;
        (last, average)
    };
    let d: Vec<(f64, f64)> = [0, 2]
        .iter()
        .map(|&s| {
            let (x, y) = (finals(b.path(), s), finals(a.path(), s));
            (x.0 - y.0, x.1 - y.1)
        })
        .collect();
    for table in &c.yardsticks {
        assert_eq!(table.reference.as_deref(), Some("bc-16"));
        let p = &table.paired[0];
        assert_eq!((p.algorithm.as_str(), p.final_difference.seeds), ("bc-8", 2));
        assert!((p.final_difference.mean - (d[0].0 + d[1].0) / 2.0).abs() < 1e-9);
        assert!((p.final_difference.std_error - (d[0].0 - d[1].0).abs() / 2.0).abs() < 1e-9);
        assert!((p.average_difference.mean - (d[0].1 + d[1].1) / 2.0).abs() < 1e-9);
        assert_eq!(table.rows[0].final_return.seeds, 3, "bc-8 keeps 3 seeds");
    }
    let md = markdown(&c);
    assert!(md.contains("| bc-16 | 2 | "), "{md}");
    assert!(
        md.contains(&format!("| bc-8 | {} | bc | 0, 1, 2 |", a.path().display())),
        "{md}"
    );
    // Other data, an unknown reference, a label twice, no runs: refused, naming the flag.
    pendulum(&cfg(other.path(), 8, 5)).unwrap();
    let with_other = [entries[0].clone(), entry("five", other.path(), "bc")];
    let e = compare(&with_other, "bc-8").unwrap_err();
    assert!(
        matches!(e, CompareError::OtherData { .. }) && e.flag() == Some("--run"),
        "{e}"
    );
    let e = compare(&entries, "bcq").unwrap_err();
    assert_eq!(e.flag(), Some("--reference"), "{e}");
    let e = compare(&[entries[0].clone(), entries[0].clone()], "bc-8").unwrap_err();
    assert!(matches!(e, CompareError::DuplicateLabel(_)), "{e}");
    let e = compare(&[entries[0].clone(), entry("bcq", a.path(), "bcq")], "bc-8").unwrap_err();
    assert!(e.to_string().contains("no finished run of bcq"), "{e}");
    assert!("no-equals-sign".parse::<Entry>().is_err() && "x=dir-only".parse::<Entry>().is_err());
}
