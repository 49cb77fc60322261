//! `bopah bench chaos --kills N --seed S`: a crash campaign against the real binary. On SQLite
//! one server; given `--database-url`, an API server and two worker processes on a scratch
//! PostgreSQL database ([`processes`]). `--clients` clients run a mixed load: uploads (some
//! sent slowly over a raw socket, so that a kill cuts them mid-body), job submissions (few
//! seeds, so that the same job is run again and again), cancels, deletes, polls, `act` calls and
//! hostile requests that must be refused with a 4xx. At a random moment a random process gets
//! SIGKILL and is started again; then the client-side [`ledger`] of every acknowledged request
//! is checked against the server: what is new since the last check and a sample of 200 older
//! datasets and jobs after each restart, everything after every tenth. After the last kill
//! the load stops, every job must end, and everything is checked once more. With `--kills 0` the load runs for `--seconds` without kills.
//!
//! Any response with status 5xx is a violation. Connection errors are expected only while a
//! process is down and are counted. The seed fixes the data, the choice of operations and the
//! kill times; what the processes interleave is the machine's.

pub mod ledger;
pub mod processes;

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use hyper::http::Method;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::json;
use sha2::{Digest, Sha256};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use self::ledger::{JobKey, Ledger, Tally};
use self::processes::{Cluster, Role};
use crate::http_client::Client;

/// Settings of one campaign.
#[derive(Debug, Clone)]
pub struct ChaosBench {
    pub kills: usize,
    pub seed: u64,
    pub clients: usize,
    /// With no kills: seconds of load.
    pub seconds: f64,
    /// A PostgreSQL server whose role may CREATE DATABASE (none: SQLite).
    pub database_url: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChaosReport {
    pub backend: String,
    pub kills: usize,
    pub kills_of_api: usize,
    pub kills_of_workers: usize,
    pub seed: u64,
    pub clients: usize,
    pub seconds: f64,
    pub requests: usize,
    pub responses_5xx: usize,
    pub connection_errors: usize,
    pub hostile_requests: usize,
    pub hostile_refused_4xx: usize,
    pub slow_uploads_started: usize,
    #[serde(flatten)]
    pub tally: Tally,
}

/// Counters shared by the clients.
#[derive(Debug, Default)]
struct Counters {
    requests: AtomicUsize,
    responses_5xx: AtomicUsize,
    connection_errors: AtomicUsize,
    hostile: AtomicUsize,
    hostile_4xx: AtomicUsize,
    slow_uploads: AtomicUsize,
}

/// A tabular upload of a few episodes over `states` states and 2 actions (JSON lines).
fn tabular_body(rng: &mut ChaCha8Rng, states: u64) -> String {
    let mut out = String::new();
    for e in 0..rng.gen_range(3..10) {
        let len = rng.gen_range(2..12);
        let mut s = rng.gen_range(0..states);
        for t in 0..len {
            let a = rng.gen_range(0..2);
            let s2 = rng.gen_range(0..states);
            let r: f64 = (rng.gen_range(0..100) as f64) / 10.0;
            let last = t + 1 == len;
            out.push_str(
                &json!({"episode": e, "step": t, "state": s, "action": a, "reward": r, "next_state": s2,
                        "terminal": last && s2 == 0, "timeout": last && s2 != 0})
                .to_string(),
            );
            out.push('\n');
            s = s2;
        }
    }
    out
}

fn sha256_hex(bytes: &[u8]) -> String {
    crate::store::files::hex(&Sha256::digest(bytes))
}

/// One request, counted; `None` when the connection failed (or took over 20 s).
async fn counted(
    c: &Counters,
    f: impl std::future::Future<Output = anyhow::Result<crate::http_client::Reply>>,
) -> Option<crate::http_client::Reply> {
    c.requests.fetch_add(1, Ordering::Relaxed);
    match tokio::time::timeout(Duration::from_secs(20), f).await {
        Ok(Ok(r)) => {
            if r.status >= 500 {
                c.responses_5xx.fetch_add(1, Ordering::Relaxed);
                tracing::error!(status = r.status, body = %r.text(), "5xx");
            }
            Some(r)
        }
        _ => {
            c.connection_errors.fetch_add(1, Ordering::Relaxed);
            // The process is down: do not spin against a closed port.
            tokio::time::sleep(Duration::from_millis(20)).await;
            None
        }
    }
}

/// An upload sent over a raw socket in chunks with pauses, so a kill may cut it mid-body.
async fn slow_upload(addr: &str, body: &str, rng_pause: u64) -> Option<(u16, String)> {
    let mut stream = tokio::net::TcpStream::connect(addr).await.ok()?;
    let head = format!(
        "POST /v1/datasets?name=slow&format=jsonl HTTP/1.1\r\nhost: {addr}\r\ncontent-type: application/x-ndjson\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).await.ok()?;
    for chunk in body.as_bytes().chunks(body.len().div_ceil(4).max(1)) {
        tokio::time::sleep(Duration::from_millis(20 + rng_pause % 150)).await;
        stream.write_all(chunk).await.ok()?;
    }
    let mut answer = Vec::new();
    tokio::time::timeout(Duration::from_secs(20), stream.read_to_end(&mut answer))
        .await
        .ok()?
        .ok()?;
    let text = String::from_utf8_lossy(&answer).to_string();
    let status = text.split(' ').nth(1)?.parse().ok()?;
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    Some((status, body))
}

/// Requests the server must refuse with a 4xx (issue 15 §4's cases among them).
fn hostile(rng: &mut ChaCha8Rng) -> (Method, String, Option<&'static str>, String) {
    let jsonl = Some("application/x-ndjson");
    match rng.gen_range(0..8) {
        0 => (
            Method::POST,
            "/v1/datasets?name=h&format=jsonl&states=4294967295&actions=4".into(),
            jsonl,
            r#"{"episode":0,"step":0,"state":0,"action":0,"reward":0,"next_state":1,"terminal":true}"#.into(),
        ),
        1 => (
            Method::POST,
            "/v1/datasets?name=h&format=jsonl".into(),
            jsonl,
            r#"{"episode":0,"step":0,"state":4294967294,"action":0,"reward":0,"next_state":1,"terminal":true}"#.into(),
        ),
        2 => (
            Method::POST,
            "/v1/datasets?name=h&format=jsonl".into(),
            jsonl,
            r#"{"episode":0,"step":0,"state":1,"state":99999,"action":0,"reward":0,"next_state":1,"terminal":true}"#
                .into(),
        ),
        3 => (
            Method::POST,
            "/v1/datasets?name=h&format=jsonl".into(),
            jsonl,
            r#"{"episode":0,"step":0,"state":0,"action":0,"reward":NaN,"next_state":1,"terminal":true}"#.into(),
        ),
        4 => (Method::GET, "/v1/no-such-route".into(), None, String::new()),
        5 => (
            Method::POST,
            "/v1/jobs".into(),
            Some("application/json"),
            r#"{"dataset_id": "00000000-0000-4000-8000-000000000000", "algorithm": "bopah", "seed": 0}"#.into(),
        ),
        6 => (
            Method::POST,
            "/v1/jobs".into(),
            Some("application/json"),
            r#"{"dataset_id": 7, "algorithm": "nope"}"#.into(),
        ),
        _ => (Method::GET, format!("/v1/jobs/{}", "A".repeat(36)), None, String::new()),
    }
}

/// One client's load until `stop`.
async fn client_loop(
    client: Client,
    addr: String,
    ledger: Arc<Ledger>,
    counters: Arc<Counters>,
    stop: Arc<AtomicBool>,
    seed: u64,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c = &*counters;
    while !stop.load(Ordering::Relaxed) {
        let op = rng.gen_range(0..100);
        let r: usize = rng.gen();
        match op {
            0..=11 => {
                let states = rng.gen_range(3..6);
                let body = tabular_body(&mut rng, states);
                let sha = sha256_hex(body.as_bytes());
                ledger.attempted(&sha);
                let path = format!("/v1/datasets?name=c&format=jsonl&states={states}&actions=2");
                if let Some(reply) =
                    counted(c, client.send(Method::POST, &path, Some("application/x-ndjson"), body)).await
                {
                    if reply.status == 201 {
                        let got = reply.json()["sha256"].as_str().unwrap_or("").to_string();
                        if got != sha {
                            ledger.violation(format!("upload acknowledged with sha256 {got}, sent {sha}"));
                        }
                        ledger.dataset(reply.json()["id"].as_str().unwrap_or(""), &sha, states);
                    }
                }
            }
            12..=15 => {
                let states = rng.gen_range(3..6);
                let body = tabular_body(&mut rng, states);
                let sha = sha256_hex(body.as_bytes());
                ledger.attempted(&sha);
                counters.slow_uploads.fetch_add(1, Ordering::Relaxed);
                c.requests.fetch_add(1, Ordering::Relaxed);
                match slow_upload(&addr, &body, rng.gen()).await {
                    Some((201, answer)) => {
                        let v: serde_json::Value = serde_json::from_str(&answer).unwrap_or_default();
                        if v["sha256"].as_str() != Some(&sha) {
                            ledger.violation(format!("slow upload acknowledged with another sha256: {answer}"));
                        }
                        let s = v["states"].as_u64().unwrap_or(states);
                        ledger.dataset(v["id"].as_str().unwrap_or(""), &sha, s);
                    }
                    Some((status, answer)) if status >= 500 => {
                        c.responses_5xx.fetch_add(1, Ordering::Relaxed);
                        tracing::error!(status, %answer, "5xx to a slow upload");
                    }
                    Some(_) => {}
                    None => {
                        c.connection_errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            16..=45 => {
                let Some((dataset, states)) = ledger.pick_dataset(r) else {
                    continue;
                };
                // Mostly short jobs, and some long enough (up to about a second) for a kill to
                // land while they run.
                let (algorithm, params) = match rng.gen_range(0..6) {
                    0 => ("basic-rl", json!({})),
                    1 => ("spibb", json!({"n_wedge": 5})),
                    2 => (
                        "bopah",
                        json!({"dof": "per-state", "folds": 2, "max_iterations": rng.gen_range(5000..40000)}),
                    ),
                    _ => (
                        "bopah",
                        json!({"dof": "per-state", "folds": 2, "max_iterations": rng.gen_range(20..400)}),
                    ),
                };
                let body = json!({"dataset_id": dataset, "algorithm": algorithm, "params": params, "seed": rng.gen_range(0..2)});
                if let Some(reply) = counted(c, client.post_json("/v1/jobs", &body)).await {
                    if reply.status == 202 {
                        let key = JobKey {
                            dataset: dataset.clone(),
                            body: body.to_string(),
                            states,
                        };
                        ledger.job(reply.json()["id"].as_str().unwrap_or(""), key);
                    }
                }
            }
            46..=52 => {
                let Some(job) = ledger.pick_job(r) else { continue };
                if let Some(reply) = counted(c, client.post_json(&format!("/v1/jobs/{job}/cancel"), &json!({}))).await {
                    if reply.status == 202 {
                        ledger.must_cancel(&job);
                    }
                }
            }
            53..=56 => {
                let Some((dataset, _)) = ledger.pick_dataset(r) else {
                    continue;
                };
                ledger.delete_asked(&dataset);
                if let Some(reply) = counted(c, client.delete(&format!("/v1/datasets/{dataset}"))).await {
                    if reply.status == 204 || reply.status == 200 {
                        ledger.deleted(&dataset);
                    }
                }
            }
            57..=84 => {
                let Some(job) = ledger.pick_job(r) else { continue };
                if let Some(reply) = counted(c, client.get(&format!("/v1/jobs/{job}"))).await {
                    let j = reply.json();
                    if let (Some(p), "succeeded") = (j["policy_id"].as_str(), j["status"].as_str().unwrap_or("")) {
                        let body = json!({"states": [0, 1, 2], "mode": "greedy"});
                        counted(c, client.post_json(&format!("/v1/policies/{p}/act"), &body)).await;
                    }
                }
            }
            _ => {
                let (method, path, ct, body) = hostile(&mut rng);
                counters.hostile.fetch_add(1, Ordering::Relaxed);
                if let Some(reply) = counted(c, client.send(method, &path, ct, body)).await {
                    if (400..500).contains(&reply.status) {
                        counters.hostile_4xx.fetch_add(1, Ordering::Relaxed);
                    } else {
                        ledger.violation(format!("hostile {path} answered {}: {}", reply.status, reply.text()));
                    }
                }
            }
        }
    }
}

/// Run the campaign.
pub async fn run(cfg: &ChaosBench) -> anyhow::Result<ChaosReport> {
    let binary = std::env::current_exe().context("this executable")?;
    let dir = super::load::tempfile_dir()?;
    let scratch = match &cfg.database_url {
        Some(admin) => Some(super::queue::Scratch::make(admin, cfg.seed, "chaos").await?),
        None => None,
    };
    let mut cluster = Cluster::start(&binary, &dir, scratch.as_ref().map(|s| s.url.clone())).await?;
    let ledger = Arc::new(Ledger::default());
    let counters = Arc::new(Counters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let addr = cluster.client.base().trim_start_matches("http://").to_string();
    let clients: Vec<_> = (0..cfg.clients)
        .map(|i| {
            tokio::spawn(client_loop(
                cluster.client.clone(),
                addr.clone(),
                ledger.clone(),
                counters.clone(),
                stop.clone(),
                cfg.seed.wrapping_mul(1000).wrapping_add(i as u64),
            ))
        })
        .collect();
    let start = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (mut kills_of_api, mut kills_of_workers) = (0, 0);
    if cfg.kills == 0 {
        tokio::time::sleep(Duration::from_secs_f64(cfg.seconds)).await;
    }
    for k in 0..cfg.kills {
        tokio::time::sleep(Duration::from_millis(rng.gen_range(200..2500))).await;
        let i = rng.gen_range(0..cluster.members.len());
        match cluster.members[i].role {
            Role::Api => kills_of_api += 1,
            Role::Worker => kills_of_workers += 1,
        }
        cluster.kill_and_restart(i).await?;
        // Every tenth check is full; the others check what is new and a sample of the rest.
        let full = (k + 1) % 10 == 0;
        let tally = ledger
            .check(&cluster.client, full, false, 200, cfg.seed + k as u64)
            .await?;
        if (k + 1) % 10 == 0 {
            tracing::info!(
                kills = k + 1,
                jobs = tally.jobs_acknowledged,
                violations = tally.violations.len(),
                "chaos"
            );
            eprintln!(
                "{} kills: {} datasets, {} jobs, {} violations",
                k + 1,
                tally.datasets_acknowledged,
                tally.jobs_acknowledged,
                tally.violations.len()
            );
        }
    }
    stop.store(true, Ordering::Relaxed);
    for c in clients {
        let _ = c.await;
    }
    // Every job must end now that the load has stopped (leases of killed workers expire). The
    // backlog may take a while; a job is stuck when the count of unfinished jobs has not gone
    // down for two minutes.
    let (mut left, mut moved) = (i64::MAX, Instant::now());
    loop {
        let r = cluster.client.get("/v1/jobs?status=queued&limit=1").await?;
        let queued = r.json()["total"].as_i64().context("the job list's total")?;
        let r = cluster.client.get("/v1/jobs?status=running&limit=1").await?;
        let running = r.json()["total"].as_i64().context("the job list's total")?;
        if queued + running < left {
            (left, moved) = (queued + running, Instant::now());
        }
        if left == 0 || moved.elapsed() > Duration::from_secs(120) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let tally = ledger.check(&cluster.client, true, true, 0, cfg.seed).await?;
    let seconds = start.elapsed().as_secs_f64();
    cluster.stop();
    drop(cluster);
    if let Some(s) = scratch {
        s.drop_database().await;
    }
    let _ = std::fs::remove_dir_all(&dir);
    let c = &*counters;
    Ok(ChaosReport {
        backend: if cfg.database_url.is_some() {
            "postgres"
        } else {
            "sqlite"
        }
        .into(),
        kills: cfg.kills,
        kills_of_api,
        kills_of_workers,
        seed: cfg.seed,
        clients: cfg.clients,
        seconds,
        requests: c.requests.load(Ordering::Relaxed),
        responses_5xx: c.responses_5xx.load(Ordering::Relaxed),
        connection_errors: c.connection_errors.load(Ordering::Relaxed),
        hostile_requests: c.hostile.load(Ordering::Relaxed),
        hostile_refused_4xx: c.hostile_4xx.load(Ordering::Relaxed),
        slow_uploads_started: c.slow_uploads.load(Ordering::Relaxed),
        tally,
    })
}
