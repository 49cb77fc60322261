//! Upload the fixture's N = 100 trajectories, train BOPAH and every baseline, and check each
//! result against `bopah tabular solve` on the same data; then query actions in all modes.

use std::process::Command;

use serde_json::{json, Value};

use crate::helpers::{fixture, fixture_rows, spawn_app};

/// The problem file `tabular solve` needs for the same data: R is the mean logged reward per
/// (s, a), computed here from the rows, 0 where unseen.
fn problem_file(dir: &std::path::Path) -> String {
    let f = fixture();
    let (s_n, a_n) = (50, 4);
    let mut sum = vec![vec![0.0f64; a_n]; s_n];
    let mut n = vec![vec![0.0f64; a_n]; s_n];
    for r in fixture_rows("N100") {
        let (s, a) = (
            r["state"].as_u64().unwrap() as usize,
            r["action"].as_u64().unwrap() as usize,
        );
        sum[s][a] += r["reward"].as_f64().unwrap();
        n[s][a] += 1.0;
    }
    let reward: Vec<Vec<f64>> = (0..s_n)
        .map(|s| {
            (0..a_n)
                .map(|a| if n[s][a] > 0.0 { sum[s][a] / n[s][a] } else { 0.0 })
                .collect()
        })
        .collect();
    let problem = json!({
        "S": s_n, "A": a_n, "gamma": 0.95, "initial_state": 0, "absorbing_state": 49,
        "R": reward, "pi_b": f["pi_b"], "trajectories": f["N100"]["trajectories"],
    });
    let path = dir.join("problem.json");
    std::fs::write(&path, problem.to_string()).unwrap();
    path.to_string_lossy().into_owned()
}

fn cli_solve(problem: &str, args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_bopah"))
        .args(["tabular", "solve", "--problem", problem])
        .args(args)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn close(a: &Value, b: &Value, what: &str) {
    let (x, y) = (a.as_f64().unwrap(), b.as_f64().unwrap());
    assert!(
        (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
        "{what}: service {x} vs cli {y}"
    );
}

fn close_arrays(a: &Value, b: &Value, what: &str) {
    let (a, b) = (a.as_array().unwrap(), b.as_array().unwrap());
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        if x.is_array() {
            close_arrays(x, y, &format!("{what}[{i}]"));
        } else {
            close(x, y, &format!("{what}[{i}]"));
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_algorithm_trained_through_the_service_matches_the_command_line() {
    let app = spawn_app().await;
    let dataset = app.upload_fixture("N100").await;
    let shown = app.get(&format!("/v1/datasets/{dataset}")).await.json();
    assert_eq!(
        (shown["episodes"].as_i64(), shown["transitions"].as_i64()),
        (Some(100), Some(fixture_rows("N100").len() as i64))
    );
    let visits: i64 = shown["summary"]["state_visits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .sum();
    assert_eq!(visits, shown["transitions"].as_i64().unwrap());

    let problem = problem_file(app.dir.path());
    let pi_b = fixture()["pi_b"].clone();
    let cases: Vec<(&str, Value, Vec<&str>)> = vec![
        ("bopah", json!({"dof": 1}), vec!["--dof", "1"]),
        (
            "bopah",
            json!({"dof": "per-state", "profile": "paper"}),
            vec!["--dof", "per-state", "--profile", "paper"],
        ),
        ("basic-rl", json!({}), vec![]),
        ("ramdp", json!({"kappa": 0.01}), vec!["--kappa", "0.01"]),
        ("robust-mdp", json!({"delta": 0.1}), vec!["--delta", "0.1"]),
        ("spibb", json!({"n_wedge": 5}), vec!["--n-wedge", "5"]),
        ("spibb-leq", json!({"n_wedge": 10}), vec!["--n-wedge", "10"]),
    ];
    let mut jobs = Vec::new();
    for (algorithm, mut params, _) in cases.clone() {
        params["behaviour_policy"] = pi_b.clone();
        params["absorbing_state"] = json!(49);
        let r = app.submit(&dataset, algorithm, params).await;
        assert_eq!(r.status, 202, "{}", r.text());
        assert_eq!(r.json()["status"], "queued");
        jobs.push(r.json()["id"].as_str().unwrap().to_string());
    }
    for ((algorithm, _, args), job) in cases.iter().zip(&jobs) {
        let done = app.wait_finished(job).await;
        assert_eq!(done["status"], "succeeded", "{done}");
        let result = app.get(&format!("/v1/jobs/{job}/result")).await.json();
        let mut cli_args = vec!["--algorithm", algorithm];
        cli_args.extend(args);
        let cli = cli_solve(&problem, &cli_args);
        if *algorithm == "bopah" {
            close(
                &result["validation_return"],
                &cli["validation_return"],
                "validation_return",
            );
            close_arrays(&result["alpha"]["values"], &cli["alpha"], "alpha");
            assert!(!result["validation_curve"].as_array().unwrap().is_empty());
        } else {
            assert!(result["alpha"].is_null());
        }
        let policy_id = done["policy_id"].as_str().unwrap();
        assert_eq!(result["policy_id"], policy_id);
        let file = app.get(&format!("/v1/policies/{policy_id}/download")).await.json();
        assert_eq!(file["format"], "bopah.tabular-policy");
        close_arrays(&file["probabilities"], &cli["policy"], &format!("{algorithm} policy"));
    }

    // Action queries against BOPAH's (D = 1) policy, in all three modes.
    let job = app.get(&format!("/v1/jobs/{}", jobs[0])).await.json();
    let policy_id = job["policy_id"].as_str().unwrap().to_string();
    let table = app.get(&format!("/v1/policies/{policy_id}/download")).await.json()["probabilities"].clone();
    let states: Vec<usize> = (0..50).chain([0, 0, 3]).collect();
    let act = |mode: &str, seed: Option<u64>| {
        let mut body = json!({"states": states, "mode": mode});
        if let Some(s) = seed {
            body["seed"] = json!(s);
        }
        let (app, path) = (&app, format!("/v1/policies/{policy_id}/act"));
        async move { app.post_json(&path, &body).await.json() }
    };
    let greedy = act("greedy", None).await;
    let dist = act("distribution", None).await;
    for (i, &s) in states.iter().enumerate() {
        let row: Vec<f64> = table[s]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.as_f64().unwrap())
            .collect();
        let best = (0..4).fold(0, |b, a| if row[a] > row[b] { a } else { b });
        assert_eq!(greedy["actions"][i].as_u64(), Some(best as u64));
        assert!((greedy["log_probs"][i].as_f64().unwrap() - row[best].ln()).abs() < 1e-12);
        close_arrays(&dist["probabilities"][i], &table[s], "distribution row");
    }
    let (a, b, c) = (
        act("sample", Some(3)).await,
        act("sample", Some(3)).await,
        act("sample", Some(4)).await,
    );
    assert_eq!(a["actions"], b["actions"], "the same seed gives the same samples");
    assert_eq!(a["seed"], 3);
    for (i, &s) in states.iter().enumerate() {
        let k = a["actions"][i].as_u64().unwrap() as usize;
        let p = table[s][k].as_f64().unwrap();
        assert!(p > 0.0, "sampled an action of probability 0");
        assert!((a["log_probs"][i].as_f64().unwrap() - p.ln()).abs() < 1e-12);
    }
    assert!(c["actions"].is_array());
    let out_of_range = app
        .post_json(
            &format!("/v1/policies/{policy_id}/act"),
            &json!({"states": [0, 50], "mode": "greedy"}),
        )
        .await;
    assert_eq!(
        (out_of_range.status, out_of_range.error_code()),
        (422, "state_out_of_range".into())
    );
    assert_eq!(out_of_range.json()["error"]["field"], "states[1]");
    app.stop().await;
}
