//! The command line as scripts use it: output shape, agreement with the library, and clear
//! non-zero exits on bad input.

use std::process::Command;

use serde_json::Value;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/bopah_tabular_seed0_zeta0.9.json"
);

fn bopah(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_bopah"))
        .args(args)
        .output()
        .expect("binary runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn fixture() -> Value {
    serde_json::from_str(&std::fs::read_to_string(FIXTURE).unwrap()).unwrap()
}

fn write_problem(name: &str, v: &Value) -> String {
    let dir = std::env::temp_dir().join(format!("bopah-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, v.to_string()).unwrap();
    path.to_string_lossy().into_owned()
}

#[test]
fn solve_prints_the_documented_json_and_the_fixture_value() {
    let (code, stdout, stderr) = bopah(&[
        "tabular",
        "solve",
        "--problem",
        FIXTURE,
        "--trajectories-key",
        "N10.trajectories",
        "--algorithm",
        "basic-rl",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    for key in [
        "algorithm",
        "policy",
        "value",
        "alpha",
        "initial_hypergradient",
        "iterations",
        "seconds",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["algorithm"], "basic-rl");
    assert_eq!(v["policy"].as_array().unwrap().len(), 50);
    assert_eq!(v["policy"][0].as_array().unwrap().len(), 4);
    assert!(v["alpha"].is_null());
    let expected = fixture()["N10"]["V_mbrl"].as_f64().unwrap();
    assert!((v["value"].as_f64().unwrap() - expected).abs() < 1e-8);
}

#[test]
fn solve_bopah_reports_alpha_and_the_initial_hypergradient() {
    let (code, stdout, stderr) = bopah(&[
        "tabular",
        "solve",
        "--problem",
        FIXTURE,
        "--trajectories-key",
        "N10.trajectories",
        "--algorithm",
        "bopah",
        "--dof",
        "50",
        "--profile",
        "reference",
        "--seed",
        "3",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    let f = fixture();
    let g0 = v["initial_hypergradient"].as_array().unwrap();
    let expected = f["N10"]["fold0_initial_grad_D50"].as_array().unwrap();
    assert_eq!(g0.len(), 50);
    for (a, b) in g0.iter().zip(expected) {
        assert!((a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-6);
    }
    assert!((v["value"].as_f64().unwrap() - f["N10"]["V_bopah_2_50"].as_f64().unwrap()).abs() < 1e-4);
}

#[test]
fn hypergradient_command_matches_the_fixture_with_one_alpha_for_all_states() {
    let (code, stdout, stderr) = bopah(&[
        "tabular",
        "hypergradient",
        "--problem",
        FIXTURE,
        "--trajectories-key",
        "N100.trajectories",
        "--alpha",
        "0.01",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    let g = v["hypergradient"].as_array().unwrap();
    let f = fixture();
    let per_state = f["N100"]["fold0_initial_grad_D50"].as_array().unwrap();
    for (a, b) in g.iter().zip(per_state) {
        assert!((a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-6);
    }
    // The global gradient is the sum of the per-state ones.
    let total: f64 = g.iter().map(|x| x.as_f64().unwrap()).sum();
    assert!((total - f["N100"]["fold0_initial_grad_D1"][0].as_f64().unwrap()).abs() < 1e-6);
    assert!(v["valid_value"].as_f64().unwrap().is_finite());
}

fn small_problem() -> Value {
    serde_json::json!({
        "S": 3, "A": 2, "gamma": 0.9, "initial_state": 0, "absorbing_state": 2,
        "R": [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]],
        "pi_b": [[0.5, 0.5], [0.5, 0.5], [0.5, 0.5]],
        "trajectories": [[[0, 0, 0.0, 1], [1, 0, 1.0, 2], [2, 0, 0.0, 2]], [[0, 1, 0.0, 2], [2, 1, 0.0, 2]]]
    })
}

fn assert_rejected(name: &str, v: &Value, field: &str) {
    let path = write_problem(name, v);
    let (code, stdout, stderr) = bopah(&["tabular", "solve", "--problem", &path, "--algorithm", "bopah"]);
    assert_eq!(
        code, 1,
        "{name}: a bad file is a runtime failure, not a usage error: {stdout}"
    );
    assert!(stdout.is_empty());
    assert!(stderr.contains(field), "{name}: stderr does not name {field}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_problem_files_exit_non_zero_naming_the_field() {
    let ok = small_problem();
    let path = write_problem("ok.json", &ok);
    assert_eq!(
        bopah(&["tabular", "solve", "--problem", &path, "--algorithm", "bopah"]).0,
        0
    );

    let mut v = ok.clone();
    v["trajectories"][1][0][3] = serde_json::json!(3);
    assert_rejected("state.json", &v, "trajectories[1][0][3]");

    let mut v = ok.clone();
    v["pi_b"][1] = serde_json::json!([0.7, 0.7]);
    assert_rejected("row.json", &v, "pi_b[1]");

    let text = ok.to_string().replace("[1,0,1.0,2]", "[1,0,NaN,2]");
    let dir = std::env::temp_dir().join(format!("bopah-cli-{}", std::process::id()));
    let nan = dir.join("nan.json");
    std::fs::write(&nan, text).unwrap();
    let (code, _, stderr) = bopah(&[
        "tabular",
        "solve",
        "--problem",
        nan.to_str().unwrap(),
        "--algorithm",
        "basic-rl",
    ]);
    assert_ne!(code, 0);
    assert!(stderr.contains("trajectories[0][1][2] (reward)"), "{stderr}");

    let mut v = ok.clone();
    v["trajectories"] = serde_json::json!([]);
    assert_rejected("empty.json", &v, "trajectories");

    let (code, _, stderr) = bopah(&["tabular", "solve", "--problem", &path, "--algorithm", "nope"]);
    assert_eq!(code, 2, "a usage error");
    assert!(
        stderr.contains("--algorithm") && stderr.contains("spibb-leq"),
        "{stderr}"
    );
    // A continuous algorithm is one of the choices, but not one `tabular solve` runs.
    let (code, _, stderr) = bopah(&["tabular", "solve", "--problem", &path, "--algorithm", "klac"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("--algorithm"), "{stderr}");
    let (code, _, stderr) = bopah(&[
        "tabular",
        "solve",
        "--problem",
        &path,
        "--algorithm",
        "ramdp",
        "--kappa=-1",
    ]);
    assert_ne!(code, 0);
    assert!(stderr.contains("--kappa"));
    let (code, _, stderr) = bopah(&[
        "tabular",
        "solve",
        "--problem",
        "/nonexistent.json",
        "--algorithm",
        "bopah",
    ]);
    assert_ne!(code, 0);
    assert!(stderr.contains("--problem"));
}

/// The `bench` commands, in a binary built with the `bench` feature.
#[cfg(feature = "bench")]
mod bench_commands {
    use super::*;

    #[test]
    fn pendulum_data_writes_upload_rows_with_timeouts_apart_from_terminals() {
        let dir = std::env::temp_dir().join(format!("bopah-pendulum-{}", std::process::id()));
        let out = dir.join("data.jsonl");
        let (code, stdout, stderr) = bopah(&[
            "bench",
            "pendulum-data",
            "--episodes",
            "2",
            "--behaviour-steps",
            "1200",
            "--seed",
            "3",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{stderr}");
        let report: Value = serde_json::from_str(&stdout).unwrap();
        let rows: Vec<Value> = std::fs::read_to_string(&out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!((rows.len(), report["transitions"].as_u64()), (400, Some(400)));
        let mut total = 0.0;
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r["episode"].as_u64(), Some((i / 200) as u64));
            assert_eq!(r["step"].as_u64(), Some((i % 200) as u64));
            assert_eq!(r["state"].as_array().unwrap().len(), 3);
            assert!(r["action"][0].as_f64().unwrap().abs() <= 2.0);
            assert_eq!(r["terminal"], false);
            assert_eq!(r["timeout"], i % 200 == 199);
            if i % 200 > 0 {
                assert_eq!(r["state"], rows[i - 1]["next_state"], "episodes are contiguous");
            }
            total += r["reward"].as_f64().unwrap();
        }
        assert!((total / 2.0 - report["behaviour_return_mean"].as_f64().unwrap()).abs() < 1e-3);
        let (code, _, stderr) = bopah(&["bench", "pendulum-data", "--out", "x.txt"]);
        assert_eq!(code, 2);
        assert!(stderr.contains("--out"));
    }

    /// A `--params` key that no algorithm of the run takes is refused before anything is
    /// written: each run gets only the keys its algorithm takes, so it would otherwise train,
    /// and be kept, without it.
    #[test]
    fn protocol_params_that_no_algorithm_takes_are_refused_before_training() {
        let dir = std::env::temp_dir().join(format!("bopah-params-{}", std::process::id()));
        let args = |algorithms: &'static str, params: &'static str| {
            let out = dir.to_str().unwrap().to_string();
            move || {
                bopah(&[
                    "bench",
                    "pendulum",
                    "--algorithms",
                    algorithms,
                    "--params",
                    params,
                    "--out",
                    &out,
                ])
            }
        };
        let (code, _, stderr) = args("bc,klac", r#"{"valid_conservatism": 10}"#)();
        assert_eq!(code, 2, "{stderr}");
        assert!(
            stderr.contains("--params") && stderr.contains("'valid_conservatism'"),
            "{stderr}"
        );
        let (code, _, stderr) = args("ac-bopah", r#"{"valid_conservatisn": 10}"#)();
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains("'valid_conservatisn'"), "{stderr}");
        assert!(!dir.exists(), "nothing is written");
    }

    /// `bench ablation`: the full setting and its seven variants, each run with its own
    /// detail (alpha-from-100 starts at 100), and the tables computed from the kept records:
    /// the paired difference is the full run's final return minus the variant's, and the level
    /// gradient is `sum_k xi_k d rho / d xi_k` of the record.
    #[test]
    fn ablation_runs_every_variant_and_pairs_them_with_the_full_setting() {
        let dir = std::env::temp_dir().join(format!("bopah-ablation-{}", std::process::id()));
        let (code, stdout, stderr) = bopah(&[
            "bench",
            "ablation",
            "--episodes",
            "10",
            "--behaviour-steps",
            "300",
            "--seeds",
            "1",
            "--steps",
            "40",
            "--hypergradient-warmup",
            "20",
            "--h-f",
            "10",
            "--hypergradient-trajectories",
            "1",
            "--eval-interval",
            "40",
            "--eval-episodes",
            "1",
            "--params",
            r#"{"hidden": 12, "kl_hidden": 16, "heads": 2, "hypergradient_actions": 3}"#,
            "--jobs",
            "2",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{stderr}");
        let report: Value = serde_json::from_str(&stdout).unwrap();
        let record = |label: &str| -> Value {
            let text = std::fs::read_to_string(dir.join(format!("runs/{label}-seed0.json"))).unwrap();
            serde_json::from_str::<Value>(&text).unwrap()["summary"].clone()
        };
        let full = record("ac-bopah");
        let alpha = report["alpha"].as_array().unwrap();
        assert_eq!(alpha.len(), 8, "the full setting and seven variants");
        for row in alpha {
            let label = row["label"].as_str().unwrap();
            let r = record(label);
            assert_eq!(r["hypergradient_steps"], 3, "{label}");
            let xi: Vec<f64> = r["xi"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let g: Vec<f64> = r["final_hypergradient"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let level: f64 = xi.iter().zip(&g).map(|(x, d)| x * d).sum();
            assert!((row["level_gradient"]["mean"].as_f64().unwrap() - level).abs() <= 1e-9 * level.abs().max(1.0));
            let mean_xi = xi.iter().sum::<f64>() / xi.len() as f64;
            if label == "alpha-from-100" {
                assert!(mean_xi > 50.0, "{label} starts at 100: {mean_xi}");
            } else {
                assert!(mean_xi < 3.0, "{label} starts at 1: {mean_xi}");
            }
            if label == "centres-20" {
                assert_eq!(xi.len(), 21, "20 centres and the remainder");
            }
        }
        for table in report["yardsticks"].as_array().unwrap() {
            let mean_action = table["yardstick"] == "mean action";
            let key = if mean_action {
                "final_mean_action_return"
            } else {
                "final_best_of_n_return"
            };
            let paired = table["paired"].as_array().unwrap();
            assert_eq!(paired.len(), 7);
            for p in paired {
                let theirs = record(p["algorithm"].as_str().unwrap())[key].as_f64().unwrap();
                let expected = full[key].as_f64().unwrap() - theirs;
                assert!(
                    (p["final_difference"]["mean"].as_f64().unwrap() - expected).abs() < 1e-9,
                    "{p}"
                );
            }
        }
        assert!(std::fs::read_to_string(dir.join("ablation.md"))
            .unwrap()
            .contains("| no-shared-level |"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// `--klac-alphas 3`: a KLAC run labelled `klac-alpha-3` that trains at alpha 3 (its
    /// reported xi), beside the plain `klac` at its default alpha of 100.
    /// A toy `bench pendulum` protocol in `dir` (10 episodes of a 300-step SAC, runs of 20
    /// steps, one evaluation episode) with `extra` flags (`--algorithms`, `--seeds`, ...).
    fn tiny_pendulum(dir: &std::path::Path, extra: &[&str]) -> (i32, String, String) {
        let mut args = vec![
            "bench",
            "pendulum",
            "--episodes",
            "10",
            "--behaviour-steps",
            "300",
            "--steps",
            "20",
            "--eval-interval",
            "20",
            "--eval-episodes",
            "1",
            "--out",
            dir.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        bopah(&args)
    }

    /// A sitting that runs a share of a protocol (a later seed, one more algorithm) summarises
    /// the whole protocol recorded in its folder: the earlier sitting's kept run, its own runs,
    /// and the run nobody made yet listed as missing.
    #[test]
    fn a_share_of_a_protocol_summarises_the_whole_protocol() {
        let dir = std::env::temp_dir().join(format!("bopah-share-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (code, _, stderr) = tiny_pendulum(&dir, &["--algorithms", "bc", "--seeds", "1"]);
        assert_eq!(code, 0, "{stderr}");
        let (code, stdout, stderr) = tiny_pendulum(&dir, &["--algorithms", "bc,klac", "--seeds", "1..2"]);
        assert_eq!(code, 0, "{stderr}");
        let report: Value = serde_json::from_str(&stdout).unwrap();
        let mut runs: Vec<(String, u64)> = report["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["algorithm"].as_str().unwrap().to_string(),
                    r["seed"].as_u64().unwrap(),
                )
            })
            .collect();
        runs.sort();
        let want: Vec<(String, u64)> = vec![("bc".into(), 0), ("bc".into(), 1), ("klac".into(), 1)];
        assert_eq!(runs, want);
        assert_eq!(report["missing_runs"], serde_json::json!(["klac-seed0"]));
        assert_eq!(
            (report["first_seed"].as_u64(), report["seeds"].as_u64()),
            (Some(0), Some(2))
        );
        let bc = report["summary"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["algorithm"] == "bc")
            .unwrap();
        assert_eq!(bc["seeds"], 2);
        let protocol: Value = serde_json::from_slice(&std::fs::read(dir.join("protocol.json")).unwrap()).unwrap();
        assert_eq!(
            (protocol["first_seed"].as_u64(), protocol["end_seed"].as_u64()),
            (Some(0), Some(2))
        );
        let labels: Vec<&str> = protocol["labels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["label"].as_str().unwrap())
            .collect();
        assert_eq!(labels, ["bc", "klac"]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn pendulum_klac_alphas_add_labelled_fixed_alpha_runs() {
        let dir = std::env::temp_dir().join(format!("bopah-klac-alphas-{}", std::process::id()));
        let (code, stdout, stderr) =
            tiny_pendulum(&dir, &["--algorithms", "klac", "--klac-alphas", "3", "--seeds", "1"]);
        assert_eq!(code, 0, "{stderr}");
        let report: Value = serde_json::from_str(&stdout).unwrap();
        let xi = |label: &str| {
            report["runs"]
                .as_array()
                .unwrap()
                .iter()
                .find(|r| r["algorithm"] == label)
                .map(|r| r["xi"].clone())
        };
        assert_eq!(xi("klac-alpha-3"), Some(serde_json::json!([3.0])));
        assert_eq!(xi("klac"), Some(serde_json::json!([100.0])));
        assert!(dir.join("runs/klac-alpha-3-seed0.json").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// SIGTERM in the middle of a run (as `pkill` at the end of a session): the run writes a
    /// checkpoint of the step it is at, not only of the last multiple of `checkpoint_interval`,
    /// the benchmark ends, and the next sitting resumes from that step to the record an
    /// uninterrupted sitting writes.
    #[cfg(unix)]
    #[test]
    fn a_stopped_protocol_keeps_the_step_it_was_at() {
        use std::io::{BufRead, BufReader};
        let dir = std::env::temp_dir().join(format!("bopah-stop-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let args = |out: &str| -> Vec<String> {
            [
                "bench",
                "pendulum",
                "--behaviour-steps",
                "600",
                "--episodes",
                "10",
                "--algorithms",
                "klac",
                "--seeds",
                "1",
                "--steps",
                "4000",
                "--eval-interval",
                "2000",
                "--eval-episodes",
                "1",
                "--out",
                out,
            ]
            .map(String::from)
            .to_vec()
        };
        let (stopped, whole) = (dir.join("stopped"), dir.join("whole"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_bopah"))
            .args(args(stopped.to_str().unwrap()))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("binary runs");
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let mut log = String::new();
        for line in lines.by_ref() {
            let line = line.unwrap();
            log.push_str(&line);
            log.push('\n');
            if line.contains("klac seed 0: started") {
                break;
            }
        }
        // KLAC's 4,000 steps at the default sizes take several seconds.
        std::thread::sleep(std::time::Duration::from_millis(1000));
        let killed = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap();
        assert!(killed.success());
        for line in lines {
            log.push_str(&line.unwrap());
            log.push('\n');
        }
        let status = child.wait().unwrap();
        assert!(!status.success(), "a stopped benchmark does not claim success: {log}");
        assert!(
            log.contains("stopping: each run in flight writes a checkpoint"),
            "{log}"
        );
        assert!(
            log.contains("stopped by a signal: klac seed 0 checkpointed at the step it was at, 0 runs not started"),
            "the last line names the run that checkpointed: {log}"
        );
        let note: Value =
            serde_json::from_str(&std::fs::read_to_string(stopped.join("runs/klac-seed0.checkpoint.json")).unwrap())
                .unwrap();
        let step = note["step"].as_u64().unwrap();
        assert!(step > 0 && step < 4000, "{note}");
        assert!(
            log.contains(&format!("klac seed 0: checkpoint at step {step} of 4000")),
            "{log}"
        );
        assert!(
            !stopped.join("runs/klac-seed0.json").exists(),
            "no record of an unfinished run"
        );

        let sitting = |out: &std::path::Path| {
            let a = args(out.to_str().unwrap());
            bopah(&a.iter().map(String::as_str).collect::<Vec<_>>())
        };
        let (code, _, stderr) = sitting(&stopped);
        assert_eq!(code, 0, "{stderr}");
        assert!(stderr.contains(&format!("(resumed from step {step})")), "{stderr}");
        let (code, _, stderr) = sitting(&whole);
        assert_eq!(code, 0, "{stderr}");
        let summary = |d: &std::path::Path| -> Value {
            let mut r: Value =
                serde_json::from_str(&std::fs::read_to_string(d.join("runs/klac-seed0.json")).unwrap()).unwrap();
            let s = r["summary"].as_object_mut().unwrap();
            for timing in ["seconds", "steps_per_second", "resumed_from"] {
                s.remove(timing);
            }
            r["summary"].take()
        };
        assert_eq!(
            summary(&stopped),
            summary(&whole),
            "the resumed run is the uninterrupted one"
        );
        // The record keeps the validation curve of every evaluation (the part before the stop
        // came back from the checkpoint), the last point's critic values being the final ones.
        let kept = summary(&stopped);
        let curve = kept["validation_curve"].as_array().unwrap();
        let steps = |points: &Value| -> Vec<u64> {
            points
                .as_array()
                .unwrap()
                .iter()
                .map(|p| p["step"].as_u64().unwrap())
                .collect()
        };
        assert_eq!(steps(&kept["validation_curve"]), vec![2000, 4000]);
        assert_eq!(steps(&kept["evaluations"]), vec![2000, 4000]);
        assert_eq!(curve[1]["critic_values"], kept["final_critic_values"]);
        assert!(curve[0]["critic_values"]["mean"].is_number(), "{kept}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A short crash campaign on SQLite: 3 SIGKILLs under load, every invariant of the ledger
    /// held, no 5xx, and the load did reach the server (datasets, jobs and reruns compared).
    #[test]
    fn a_short_chaos_campaign_finds_nothing_lost() {
        let (code, stdout, stderr) = bopah(&["bench", "chaos", "--kills", "3", "--seed", "5"]);
        assert_eq!(code, 0, "{stderr}");
        let r: Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(r["violations"], serde_json::json!([]), "{r}");
        assert_eq!(r["responses_5xx"], 0, "{r}");
        assert_eq!(r["kills"], 3);
        assert!(r["datasets_acknowledged"].as_u64() > Some(0), "{r}");
        assert!(r["jobs_succeeded"].as_u64() > Some(0), "{r}");
        assert!(r["hostile_requests"].as_u64() > Some(0), "{r}");
        assert_eq!(r["rerun_pairs_compared"], r["rerun_pairs_identical"], "{r}");
    }

    #[test]
    fn bench_argument_errors_name_the_flag_at_fault() {
        let out = std::env::temp_dir().join(format!("bopah-cli-flags-{}", std::process::id()));
        let out = out.to_string_lossy();
        for (args, flag) in [
            (vec!["bench", "pendulum", "--steps", "0", "--out", &out], "--steps"),
            (
                vec!["bench", "pendulum", "--episodes", "1", "--out", &out],
                "--episodes",
            ),
            (vec!["bench", "pendulum", "--seeds", "0", "--out", &out], "--seeds"),
            (vec!["bench", "pendulum", "--seeds", "3..3", "--out", &out], "--seeds"),
            (vec!["bench", "mujoco", "--seeds", "2..x", "--out", &out], "--seeds"),
            (vec!["bench", "random-mdp", "--seeds", "5..2", "--out", &out], "--seeds"),
            (
                vec!["bench", "compare", "--run", "no-label", "--reference", "x"],
                "--run",
            ),
            (
                vec!["bench", "compare", "--run", &format!("a={out}:bc"), "--reference", "b"],
                "--reference",
            ),
            (
                vec!["bench", "pendulum", "--klac-alphas", "1,-3", "--out", &out],
                "--klac-alphas",
            ),
            (
                vec!["bench", "alpha-sweep-continuous", "--steps", "0", "--out", &out],
                "--steps",
            ),
            (
                vec!["bench", "alpha-sweep-continuous", "--alphas", "1,-3", "--out", &out],
                "--alphas",
            ),
            (vec!["bench", "critic-step", "--batch", "0"], "--batch"),
            (
                vec!["bench", "queue", "--database-url", "mysql://db/x"],
                "--database-url",
            ),
            (vec!["bench", "queue", "--workers", "4,0"], "--workers"),
            (vec!["bench", "chaos", "--kills", "0", "--seconds", "-1"], "--seconds"),
            (vec!["bench", "chaos", "--database-url", "sqlite://x"], "--database-url"),
            (vec!["bench", "critic-step", "--hidden", "0"], "--hidden"),
        ] {
            let (code, _, stderr) = bopah(&args);
            assert_eq!(code, 2, "{args:?}: a usage error");
            assert!(stderr.contains(flag), "{args:?}: {stderr}");
            for other in ["--seeds", "--in-dim", "--steps", "--episodes", "--batch", "--hidden"] {
                if other != flag {
                    assert!(!stderr.contains(other), "{args:?} blames {other}: {stderr}");
                }
            }
        }
    }
}

/// `bopah worker` runs only on a shared store, and `--payload-dir` belongs to one: both refuse
/// before touching anything, saying why.
#[test]
fn worker_without_a_database_url_and_a_payload_dir_without_one_are_refused() {
    let dir = std::env::temp_dir().join(format!("bopah-cli-worker-{}", std::process::id()));
    let d = dir.to_string_lossy();
    let (code, _, stderr) = bopah(&["worker", "--data-dir", &d]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("needs --database-url"), "{stderr}");
    let (code, _, stderr) = bopah(&[
        "serve",
        "--listen",
        "127.0.0.1:0",
        "--data-dir",
        &d,
        "--payload-dir",
        &d,
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("--payload-dir is for a shared store"), "{stderr}");
    let (code, _, stderr) = bopah(&["serve", "--listen", "127.0.0.1:0", "--database-url", "mysql://db/x"]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("is not a postgres:// URL"), "{stderr}");
    assert!(!dir.join("bopah.db").exists(), "nothing was made");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Without the `bench` feature, `bench` is a usage error that says how to build it.
#[cfg(not(feature = "bench"))]
#[test]
fn bench_without_the_feature_is_a_usage_error_naming_it() {
    let (code, stdout, stderr) = bopah(&["bench", "pendulum-data", "--out", "x.jsonl"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stdout.is_empty());
    assert!(
        stderr.contains("bench pendulum-data") && stderr.contains("--features bench"),
        "{stderr}"
    );
}

/// `bench mujoco-data`, in a binary built with the `bench` and `mujoco` features (through
/// scripts/mujoco.sh, which sets BOPAH_MUJOCO_ASSETS for the child).
#[cfg(all(feature = "bench", feature = "mujoco"))]
mod mujoco_commands {
    use super::*;

    fn rows(path: &std::path::Path) -> Vec<Value> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    /// Hopper's unhealthy rule read off an observation (`qpos[1:]`, then `qvel` clipped to ±10):
    /// `Some(true)` when it is surely unhealthy, `Some(false)` surely healthy, `None` when a
    /// clipped velocity hides whether a state coordinate passed 100.
    fn hopper_unhealthy(observation: &[Value]) -> Option<bool> {
        let x: Vec<f64> = observation.iter().map(|v| v.as_f64().unwrap()).collect();
        let (z, angle) = (x[0], x[1]);
        if z <= 0.7 || angle.abs() >= 0.2 || x[1..5].iter().any(|q| q.abs() >= 100.0) {
            return Some(true);
        }
        if x[5..].iter().any(|v| v.abs() >= 10.0) {
            return None;
        }
        Some(false)
    }

    #[test]
    fn mujoco_data_writes_hopper_rows_that_end_where_the_hopper_falls() {
        let dir = std::env::temp_dir().join(format!("bopah-mujoco-data-{}", std::process::id()));
        let run = |name: &str| {
            let out = dir.join(name);
            let args = [
                "bench",
                "mujoco-data",
                "--env",
                "hopper-v4",
                "--episodes",
                "4",
                "--behaviour-steps",
                "400",
                "--seed",
                "5",
                "--out",
                out.to_str().unwrap(),
            ];
            let (code, stdout, stderr) = bopah(&args);
            assert_eq!(code, 0, "{stderr}");
            (out, serde_json::from_str::<Value>(&stdout).unwrap())
        };
        let (first, report) = run("a.jsonl");
        let (second, again) = run("b.jsonl");
        let bytes = std::fs::read(&first).unwrap();
        assert_eq!(bytes, std::fs::read(&second).unwrap(), "same seed, same file");
        assert_eq!(report["sha256"], again["sha256"]);
        use sha2::Digest;
        let digest: String = sha2::Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(report["sha256"], digest.as_str(), "the reported checksum is the file's");

        let rows = rows(&first);
        assert_eq!(report["transitions"].as_u64(), Some(rows.len() as u64));
        let mut episodes = 0;
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r["state"].as_array().unwrap().len(), 11);
            assert_eq!(r["action"].as_array().unwrap().len(), 3);
            assert!(r["action"]
                .as_array()
                .unwrap()
                .iter()
                .all(|a| a.as_f64().unwrap().abs() <= 1.0));
            let last = i + 1 == rows.len() || rows[i + 1]["episode"] != r["episode"];
            let (terminal, timeout) = (r["terminal"].as_bool().unwrap(), r["timeout"].as_bool().unwrap());
            assert_eq!(
                terminal || timeout,
                last,
                "row {i}: an episode ends at a terminal or the time limit"
            );
            assert_eq!(
                timeout,
                r["step"].as_u64() == Some(999),
                "row {i}: the 1,000-step limit"
            );
            if let Some(unhealthy) = hopper_unhealthy(r["next_state"].as_array().unwrap()) {
                assert_eq!(terminal, unhealthy, "row {i}: terminal exactly when unhealthy");
            }
            if last {
                episodes += 1;
            } else {
                assert_eq!(r["next_state"], rows[i + 1]["state"], "row {i}: contiguous");
            }
        }
        assert_eq!(episodes, 4);
        assert!(rows.iter().any(|r| r["terminal"] == true), "an early policy falls");

        let (code, _, stderr) = bopah(&["bench", "mujoco-data", "--env", "pendulum-v1", "--out", "x.jsonl"]);
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains("--env"), "{stderr}");
        let (code, _, stderr) = bopah(&[
            "bench",
            "mujoco-data",
            "--env",
            "hopper-v4",
            "--mujoco-assets",
            "/nonexistent",
            "--out",
            "x.jsonl",
        ]);
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains("--mujoco-assets"), "{stderr}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// `bench mujoco` on a tiny Hopper protocol: every run evaluated in Hopper at each interval
    /// (a Hopper episode earns the healthy reward until it falls, so returns are positive; a
    /// Pendulum one never is), KLAC at the protocol's alpha 1, and a second sitting that keeps
    /// the finished runs instead of training them again.
    #[test]
    fn bench_mujoco_evaluates_in_hopper_and_keeps_its_runs() {
        let dir = std::env::temp_dir().join(format!("bopah-bench-mujoco-{}", std::process::id()));
        let out = dir.join("hopper");
        let args = [
            "bench",
            "mujoco",
            "--env",
            "hopper-v4",
            "--episodes",
            "6",
            "--behaviour-steps",
            "300",
            "--algorithms",
            "bc,klac",
            "--seeds",
            "2",
            "--steps",
            "40",
            "--eval-interval",
            "20",
            "--eval-episodes",
            "3",
            "--jobs",
            "2",
            "--out",
            out.to_str().unwrap(),
        ];
        let (code, stdout, stderr) = bopah(&args);
        assert_eq!(code, 0, "{stderr}");
        assert!(stderr.contains("behaviour data trained"), "{stderr}");
        let first: Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(first["environment"], "hopper-v4");
        let runs = first["runs"].as_array().unwrap();
        assert_eq!(runs.len(), 4, "two algorithms, two seeds");
        for r in runs {
            let steps: Vec<u64> = r["evaluations"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| e["step"].as_u64().unwrap())
                .collect();
            assert_eq!(steps, [20, 40], "{r}");
            for e in r["evaluations"].as_array().unwrap() {
                assert_eq!(e["episodes"], 3);
                let by_mean = e["mean_action_return"].as_f64().unwrap();
                assert!(by_mean > 0.0 && by_mean <= 1000.0 * 5.0, "a Hopper return: {e}");
            }
        }
        let klac = std::fs::read_to_string(out.join("runs/klac-seed0.json")).unwrap();
        let settings: Value = serde_json::from_str::<Value>(&klac).unwrap()["settings"].clone();
        let settings = settings.as_str().unwrap();
        assert!(
            settings.starts_with("hopper-v4 behaviour_steps 300 episodes 6 |"),
            "{settings}"
        );
        assert!(settings.contains(r#""algorithm":{"klac":{"alpha":1.0}}"#), "{settings}");
        // The data the runs trained on is `mujoco-data`'s with seed 0, checksum and all.
        let data = dir.join("data.npz");
        let (code, stdout, stderr) = bopah(&[
            "bench",
            "mujoco-data",
            "--env",
            "hopper-v4",
            "--episodes",
            "6",
            "--behaviour-steps",
            "300",
            "--seed",
            "0",
            "--out",
            data.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{stderr}");
        let report: Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(first["behaviour_data_sha256"], report["sha256"]);
        assert_eq!(
            std::fs::read(&data).unwrap(),
            std::fs::read(out.join("behaviour.npz")).unwrap()
        );
        assert_eq!(first["behaviour_training_returns"], report["training_returns"]);
        let (code, stdout, stderr) = bopah(&args);
        assert_eq!(code, 0, "{stderr}");
        // The second sitting reads the behaviour data and the runs it kept.
        assert!(
            stderr.contains("behaviour data kept from an earlier sitting"),
            "{stderr}"
        );
        assert_eq!(stderr.matches("kept from").count(), 5, "{stderr}");
        let again: Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(again["runs"], first["runs"], "the kept runs, as they were");
        // A record of other data (the same settings) is trained again.
        let kept = out.join("runs/klac-seed0.json");
        let mut record: Value = serde_json::from_str(&std::fs::read_to_string(&kept).unwrap()).unwrap();
        assert_eq!(record["data_sha256"], first["behaviour_data_sha256"]);
        record["data_sha256"] = serde_json::json!("0".repeat(64));
        std::fs::write(&kept, record.to_string()).unwrap();
        let (code, _, stderr) = bopah(&args);
        assert_eq!(code, 0, "{stderr}");
        assert_eq!(stderr.matches("kept from").count(), 4, "{stderr}");
        assert!(stderr.contains("klac seed 0: started"), "{stderr}");

        let (code, _, stderr) = bopah(&["bench", "mujoco", "--env", "pendulum-v1", "--out", "x"]);
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains("--env"), "{stderr}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
