//! Scale-out on PostgreSQL, with real processes: 2 API servers (`serve --workers 0`) and 3
//! `bopah worker` processes share one database and one payload directory. 30 jobs are
//! submitted through both servers; one worker is killed with SIGKILL in the middle of a job and
//! another is paused with SIGSTOP past its lease, then resumed. Every job must end exactly once,
//! succeeded, with the result an uninterrupted run of the library gives; the paused worker must
//! write nothing of the job it lost; a cancel sent to one server reaches a job on any worker.
//! Runs only when `BOPAH_TEST_DATABASE_URL` names a PostgreSQL server (`.ci/run` starts one).

use std::collections::BTreeMap;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bopah::http_client::Client;
use serde_json::{json, Value};

use crate::helpers::{direct_bopah, fixture_rows, jsonl, result_alpha};

const LEASE_SECONDS: u64 = 3;
const JOBS: usize = 30;
const SEEDS: u64 = 5;

/// A child process, killed when dropped (a failed assertion leaves nothing running).
struct Process(Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn signal(p: &Process, name: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{name}"), &p.0.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success(), "kill -{name}");
}

fn bopah(args: &[&str], url: &str, dir: &std::path::Path) -> Process {
    let child = Command::new(env!("CARGO_BIN_EXE_bopah"))
        .args(args)
        .args([
            "--database-url",
            url,
            "--lease-seconds",
            &LEASE_SECONDS.to_string(),
            "--log",
            "warn",
        ])
        .arg("--payload-dir")
        .arg(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    Process(child)
}

async fn api_server(url: &str, dir: &std::path::Path) -> (Process, Client) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let listen = format!("127.0.0.1:{port}");
    let p = bopah(&["serve", "--workers", "0", "--listen", &listen], url, dir);
    let client = Client::new(&format!("http://{listen}"));
    let start = Instant::now();
    while client.get("/healthz").await.map(|r| r.status).ok() != Some(200) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the API server did not start"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    (p, client)
}

/// The running job a worker process holds, with progress past 0 (waits up to 60 s).
async fn job_held_by(pool: &sqlx::AnyPool, worker: &Process) -> String {
    let holder = format!("%:{}", worker.0.id());
    let start = Instant::now();
    loop {
        let held: Option<String> =
            sqlx::query_scalar("SELECT id FROM jobs WHERE status = 'running' AND worker LIKE $1 AND progress_step > 0")
                .bind(&holder)
                .fetch_optional(pool)
                .await
                .unwrap();
        if let Some(id) = held {
            return id;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "worker {holder} never ran a job"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn job(client: &Client, id: &str) -> Value {
    client.get(&format!("/v1/jobs/{id}")).await.unwrap().json()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_api_servers_and_three_workers_end_every_job_once_through_a_kill_and_a_pause() {
    let Some(url) = crate::postgres::fresh_database().await else {
        return; // PostgreSQL only: the embedded store has one process by design.
    };
    let dir = tempfile::tempdir().unwrap();
    let (_a, api_a) = api_server(&url, dir.path()).await;
    let (_b, api_b) = api_server(&url, dir.path()).await;
    let pool = bopah::store::open_database(&bopah::store::Database::Postgres(url.clone()), dir.path())
        .await
        .unwrap();
    let body = jsonl(&fixture_rows("N100"));
    let r = api_a
        .send(
            hyper::http::Method::POST,
            "/v1/datasets?name=n100&format=jsonl&states=50&actions=4",
            Some("application/x-ndjson"),
            body.clone(),
        )
        .await
        .unwrap();
    assert_eq!(r.status, 201, "{}", r.text());
    let ds = r.json()["id"].as_str().unwrap().to_string();
    assert_eq!(
        api_b.get(&format!("/v1/datasets/{ds}")).await.unwrap().status,
        200,
        "both servers see it"
    );

    // 30 jobs over 5 seeds, half through each server, before any worker is up.
    let params = json!({"dof": "per-state", "max_iterations": 3000, "absorbing_state": 49});
    let mut seeds = BTreeMap::new();
    for i in 0..JOBS {
        let api = if i % 2 == 0 { &api_a } else { &api_b };
        let seed = i as u64 % SEEDS;
        let r = api
            .post_json(
                "/v1/jobs",
                &json!({"dataset_id": ds, "algorithm": "bopah", "params": params, "seed": seed}),
            )
            .await
            .unwrap();
        assert_eq!(r.status, 202, "{}", r.text());
        seeds.insert(r.json()["id"].as_str().unwrap().to_string(), seed);
    }
    let workers: Vec<Process> = (0..3)
        .map(|_| bopah(&["worker", "--workers", "1"], &url, dir.path()))
        .collect();

    // SIGKILL the first worker in the middle of a job.
    let killed = job_held_by(&pool, &workers[0]).await;
    signal(&workers[0], "KILL");
    // SIGSTOP the second past its lease: another worker takes its job over.
    let paused = job_held_by(&pool, &workers[1]).await;
    signal(&workers[1], "STOP");
    let start = Instant::now();
    loop {
        let j = job(&api_b, &paused).await;
        if j["attempts"].as_i64() >= Some(2) {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the paused worker's job was never taken over: {j}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    signal(&workers[1], "CONT");

    // Every job ends once, succeeded.
    let start = Instant::now();
    let mut ended = BTreeMap::new();
    while ended.len() < JOBS {
        for id in seeds.keys() {
            if !ended.contains_key(id) {
                let j = job(&api_a, id).await;
                if j["status"] != "queued" && j["status"] != "running" {
                    ended.insert(id.clone(), j);
                }
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "{} of {JOBS} jobs ended",
            ended.len()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    for (id, j) in &ended {
        assert_eq!(j["status"], "succeeded", "{id}: {j}");
    }
    assert!(ended[&killed]["attempts"].as_i64() >= Some(2), "{}", ended[&killed]);
    assert!(ended[&paused]["attempts"].as_i64() >= Some(2), "{}", ended[&paused]);
    let policies: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM policies")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(policies, JOBS as i64, "one policy row per job");
    // Give the resumed worker time to notice its lost lease (and remove anything it wrote).
    tokio::time::sleep(Duration::from_secs(LEASE_SECONDS)).await;
    let files = std::fs::read_dir(dir.path().join("policies")).unwrap().count();
    assert_eq!(files, JOBS, "one policy file per job: the fenced worker left none");

    // The result an uninterrupted run gives, per seed, for every job.
    let direct: Vec<_> = (0..SEEDS).map(|seed| direct_bopah(&body, &params, seed)).collect();
    for (id, seed) in &seeds {
        let result = api_b.get(&format!("/v1/jobs/{id}/result")).await.unwrap().json();
        let (alpha, validation_return) = &direct[*seed as usize];
        assert_eq!(&result_alpha(&result), alpha, "job {id}, seed {seed}");
        assert_eq!(result["validation_return"].as_f64().unwrap(), *validation_return);
    }

    // A cancel sent to one server reaches the job on whichever worker runs it.
    let long = json!({"dof": "per-state", "max_iterations": 200000, "absorbing_state": 49});
    let r = api_a
        .post_json(
            "/v1/jobs",
            &json!({"dataset_id": ds, "algorithm": "bopah", "params": long, "seed": 9}),
        )
        .await
        .unwrap();
    let id = r.json()["id"].as_str().unwrap().to_string();
    let start = Instant::now();
    while job(&api_a, &id).await["status"] != "running" {
        assert!(start.elapsed() < Duration::from_secs(60), "never ran");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let r = api_b
        .post_json(&format!("/v1/jobs/{id}/cancel"), &json!({}))
        .await
        .unwrap();
    assert_eq!(r.status, 202, "{}", r.text());
    let start = Instant::now();
    loop {
        let j = job(&api_a, &id).await;
        if j["status"] == "canceled" {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the cancel never reached the worker: {j}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    for w in &workers[1..] {
        signal(w, "TERM");
    }
}
