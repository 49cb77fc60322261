//! The real binary as a child process: a SIGTERM requeues the running job without counting the
//! attempt, a SIGKILL mid-job loses nothing, and the restarted server finishes the job with the
//! result an uninterrupted run gives.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bopah::data::limits::DatasetLimits;
use bopah::http_client::Client;
use serde_json::json;

use crate::helpers::{direct_bopah, fixture_rows, jsonl, pendulum_rows, result_alpha};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Server {
    child: Child,
    client: Client,
    /// The server's log (warnings and errors), for a failing assertion to show.
    log: tempfile::NamedTempFile,
}

impl Server {
    fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }
}

/// A server on `dir`; on PostgreSQL (`database_url`), `dir` is its payload directory and its
/// claims are leases of 3 s, so that a killed process's job is back in the queue soon.
async fn start(dir: &std::path::Path, database_url: Option<&str>) -> Server {
    start_with_lease(dir, database_url, 3).await
}

/// [`start`] with claims of `lease_seconds` on PostgreSQL.
async fn start_with_lease(dir: &std::path::Path, database_url: Option<&str>, lease_seconds: u64) -> Server {
    let port = free_port();
    let log = tempfile::NamedTempFile::new().unwrap();
    let mut command = Command::new(env!("CARGO_BIN_EXE_bopah"));
    command.arg("serve");
    if let Some(url) = database_url {
        command
            .args([
                "--database-url",
                url,
                "--lease-seconds",
                &lease_seconds.to_string(),
                "--payload-dir",
            ])
            .arg(dir);
    } else {
        command.arg("--data-dir").arg(dir);
    }
    let child = command
        .args([
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--workers",
            "1",
            "--log",
            "warn",
        ])
        .stdout(Stdio::null())
        .stderr(log.reopen().unwrap())
        .spawn()
        .unwrap();
    let client = Client::new(&format!("http://127.0.0.1:{port}"));
    let start = Instant::now();
    while client.get("/healthz").await.map(|r| r.status).ok() != Some(200) {
        assert!(start.elapsed() < Duration::from_secs(30), "the server did not start");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Server { child, client, log }
}

async fn wait_running_with_progress(client: &Client, job: &str) {
    let start = Instant::now();
    loop {
        let j = client.get(&format!("/v1/jobs/{job}")).await.unwrap().json();
        if j["status"] == "running" && j["progress"]["step"].as_i64().unwrap_or(0) > 0 {
            return;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "never ran: {j}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Poll until the job is neither queued nor running (at most 3 minutes).
async fn wait_finished(client: &Client, job: &str) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let j = client.get(&format!("/v1/jobs/{job}")).await.unwrap().json();
        if j["status"] != "queued" && j["status"] != "running" {
            return j;
        }
        assert!(start.elapsed() < Duration::from_secs(180), "not finished: {j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Upload `body` (Pendulum JSONL) and submit AC-BOPAH with `params` and `seed`: the job's id.
async fn submit_pendulum_job(client: &Client, body: &str, params: &serde_json::Value, seed: u64) -> String {
    let r = client
        .send(
            hyper::http::Method::POST,
            "/v1/datasets?name=pendulum&format=jsonl",
            Some("application/x-ndjson"),
            body.to_string(),
        )
        .await
        .unwrap();
    assert_eq!(r.status, 201, "{}", r.text());
    let ds = r.json()["id"].as_str().unwrap().to_string();
    let r = client
        .post_json(
            "/v1/jobs",
            &json!({"dataset_id": ds, "algorithm": "ac-bopah", "params": params, "seed": seed}),
        )
        .await
        .unwrap();
    assert_eq!(r.status, 202, "{}", r.text());
    r.json()["id"].as_str().unwrap().to_string()
}

/// The same job straight through the library, never interrupted.
fn uninterrupted(body: &str, params: &serde_json::Value, seed: u64) -> bopah::training::continuous::ContinuousReport {
    let data = bopah::data::continuous::parse_jsonl(body.as_bytes(), &DatasetLimits::default()).unwrap();
    let spec = bopah::data::continuous_params::continuous_job_spec(
        bopah::vocabulary::Algorithm::AcBopah,
        params,
        data.episodes.len(),
    )
    .unwrap();
    bopah::training::continuous::run_continuous_job(
        &data,
        &spec,
        seed,
        &mut |_| std::ops::ControlFlow::Continue(()),
        Default::default(),
    )
    .unwrap()
}

/// The actor's parameters of a downloaded continuous policy file.
fn served_actor(file: &serde_json::Value) -> Vec<f32> {
    file["actor"]["params"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_server_finishes_the_job_after_restart_with_the_same_result() {
    let dir = tempfile::tempdir().unwrap();
    let db = crate::postgres::fresh_database().await;
    let body = jsonl(&fixture_rows("N100"));
    let params = json!({"dof": "per-state", "max_iterations": 20000, "absorbing_state": 49});

    // First process: upload, submit, then SIGTERM while the job runs.
    let mut a = start(dir.path(), db.as_deref()).await;
    let r = a
        .client
        .send(
            hyper::http::Method::POST,
            "/v1/datasets?name=n100&format=jsonl&states=50&actions=4",
            Some("application/x-ndjson"),
            body.clone(),
        )
        .await
        .unwrap();
    assert_eq!(r.status, 201, "{}", r.text());
    let dataset = r.json();
    let ds = dataset["id"].as_str().unwrap().to_string();
    let r = a
        .client
        .post_json(
            "/v1/jobs",
            &json!({"dataset_id": ds, "algorithm": "bopah", "params": params, "seed": 1}),
        )
        .await
        .unwrap();
    let job = r.json()["id"].as_str().unwrap().to_string();
    wait_running_with_progress(&a.client, &job).await;
    let term = Command::new("kill")
        .args(["-TERM", &a.child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let status = a.child.wait().unwrap();
    assert!(status.success(), "graceful shutdown exits 0, got {status:?}");

    // Second process: the job was requeued with its attempt uncounted; SIGKILL it mid-run.
    let mut b = start(dir.path(), db.as_deref()).await;
    wait_running_with_progress(&b.client, &job).await;
    let j = b.client.get(&format!("/v1/jobs/{job}")).await.unwrap().json();
    assert_eq!(j["attempts"], 1, "the SIGTERM-interrupted attempt is not counted: {j}");
    b.child.kill().unwrap();
    b.child.wait().unwrap();

    // Third process: recovery requeues it (attempts + 1) and it finishes.
    let mut c = start(dir.path(), db.as_deref()).await;
    let done = wait_finished(&c.client, &job).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 2);
    let kept = c.client.get(&format!("/v1/datasets/{ds}")).await.unwrap().json();
    assert_eq!(kept["sha256"], dataset["sha256"], "the dataset survived");
    let result = c.client.get(&format!("/v1/jobs/{job}/result")).await.unwrap().json();
    c.child.kill().unwrap();
    c.child.wait().unwrap();

    // The same job run straight through the library, never interrupted.
    let (alpha, validation_return) = direct_bopah(&body, &params, 1);
    assert_eq!(result_alpha(&result), alpha);
    assert_eq!(result["validation_return"].as_f64().unwrap(), validation_return);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_continuous_job_killed_mid_run_resumes_from_its_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let db = crate::postgres::fresh_database().await;
    let rows = pendulum_rows(300, 5, 2);
    let body = jsonl(&rows);
    let params = json!({
        "steps": 12000, "batch_size": 16, "hidden": 16, "kl_hidden": 16, "heads": 2, "centres": 3,
        "h_f": 100, "hypergradient_warmup": 500, "hypergradient_actions": 3, "hypergradient_trajectories": 1,
        "checkpoint_interval": 500, "eval_interval": 4000, "eval_episodes": 1, "environment": "pendulum-v1",
    });
    let mut a = start(dir.path(), db.as_deref()).await;
    let job = submit_pendulum_job(&a.client, &body, &params, 3).await;
    // Kill -9 once a checkpoint is on disk and the job has gone past it.
    let checkpoint = dir.path().join("checkpoints").join(format!("{job}.safetensors"));
    let start_wait = Instant::now();
    loop {
        let j = a.client.get(&format!("/v1/jobs/{job}")).await.unwrap().json();
        let step = j["progress"]["step"].as_i64().unwrap_or(0);
        if checkpoint.exists() && step >= 1200 {
            assert_ne!(
                j["status"], "succeeded",
                "the job must still be running when killed: {j}"
            );
            break;
        }
        assert!(start_wait.elapsed() < Duration::from_secs(120), "no checkpoint: {j}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    a.child.kill().unwrap();
    a.child.wait().unwrap();

    let mut b = start(dir.path(), db.as_deref()).await;
    let done = wait_finished(&b.client, &job).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 2);
    let result = b.client.get(&format!("/v1/jobs/{job}/result")).await.unwrap().json();
    let resumed = result["resumed_from_step"].as_u64().expect("resumed from a checkpoint");
    assert!(resumed >= 500 && resumed % 500 == 0, "{resumed}");
    let policy = result["policy_id"].as_str().unwrap();
    let file = b
        .client
        .get(&format!("/v1/policies/{policy}/download"))
        .await
        .unwrap()
        .json();
    assert!(!checkpoint.exists(), "the checkpoint is removed once the job succeeded");
    b.child.kill().unwrap();
    b.child.wait().unwrap();

    let direct = uninterrupted(&body, &params, 3);
    assert_eq!(served_actor(&file), direct.policy.actor.params);
    let xi: Vec<f64> = result["alpha"]["xi"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(xi, direct.alpha.unwrap().xi);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sigterm_checkpoints_the_step_a_continuous_job_is_at() {
    let dir = tempfile::tempdir().unwrap();
    let db = crate::postgres::fresh_database().await;
    let body = jsonl(&pendulum_rows(300, 5, 2));
    // No periodic checkpoint: the only one is the shutdown's. Long enough (a few seconds) that
    // the poll below sees it running past step 700 on a fast idle machine: at 6,000 steps the
    // whole job fit inside one progress interval there, and the poll saw it only finished.
    let steps = 40_000;
    let params = json!({
        "steps": steps, "batch_size": 16, "hidden": 16, "kl_hidden": 16, "heads": 2, "centres": 3,
        "h_f": 100, "hypergradient_warmup": 500, "hypergradient_actions": 3, "hypergradient_trajectories": 1,
        "checkpoint_interval": 0, "eval_interval": 20_000, "eval_episodes": 1, "environment": "pendulum-v1",
    });
    // Leases of 60 s on PostgreSQL: this test is about the shutdown's checkpoint, and on a
    // loaded machine a 3 s lease may lapse mid-run (the job then restarts without one).
    let mut a = start_with_lease(dir.path(), db.as_deref(), 60).await;
    let job = submit_pendulum_job(&a.client, &body, &params, 4).await;
    let start_wait = Instant::now();
    let at = loop {
        let j = a.client.get(&format!("/v1/jobs/{job}")).await.unwrap().json();
        let step = j["progress"]["step"].as_u64().unwrap_or(0);
        if step >= 700 {
            assert_eq!(j["status"], "running", "{j}");
            break step;
        }
        assert!(start_wait.elapsed() < Duration::from_secs(120), "no progress: {j}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    let term = Command::new("kill")
        .args(["-TERM", &a.child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let status = a.child.wait().unwrap();
    assert!(
        status.success(),
        "graceful shutdown exits 0, got {status:?}\n{}",
        a.log()
    );
    let checkpoint = dir.path().join("checkpoints").join(format!("{job}.safetensors"));
    assert!(
        checkpoint.exists(),
        "the shutdown wrote a checkpoint (the job was at step {at}); the server's log:\n{}",
        a.log()
    );

    let mut b = start_with_lease(dir.path(), db.as_deref(), 60).await;
    let done = wait_finished(&b.client, &job).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 1, "the SIGTERM-interrupted attempt is not counted");
    let result = b.client.get(&format!("/v1/jobs/{job}/result")).await.unwrap().json();
    let resumed = result["resumed_from_step"]
        .as_u64()
        .expect("resumed from the shutdown's checkpoint");
    assert!(
        resumed >= at && resumed < steps,
        "resumed at {resumed}, the job was at {at} when stopped"
    );
    let policy = result["policy_id"].as_str().unwrap();
    let file = b
        .client
        .get(&format!("/v1/policies/{policy}/download"))
        .await
        .unwrap()
        .json();
    b.child.kill().unwrap();
    b.child.wait().unwrap();

    let direct = uninterrupted(&body, &params, 4);
    assert_eq!(served_actor(&file), direct.policy.actor.params);
}
