//! The service's load benchmark (`bopah bench load`): an in-process server on port 0 with a
//! fresh data directory; upload throughput for a large JSON-lines file, then closed-loop load
//! (C connections, each sending its next request when the last one answered) against
//! `GET /healthz` (the empty handler) and `POST /v1/policies/{id}/act` with batches of 1 and
//! 256 states, reporting requests/s and p50/p99 latency of each side by side (targets
//! interleaved over several rounds; each reports its median round).

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use axum::body::Bytes;
use hyper::http::Method;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::json;

use crate::app::Application;
use crate::config::ServeConfig;
use crate::http_client::Client;

/// Settings of one benchmark run.
#[derive(Debug, Clone)]
pub struct LoadBench {
    /// Rows of the upload file.
    pub rows: usize,
    /// Upload repeats (the median is reported).
    pub upload_repeats: usize,
    pub connections: usize,
    /// Seconds of load per target and round.
    pub seconds: f64,
    /// Rounds over all targets; each target reports its median round.
    pub rounds: usize,
    pub seed: u64,
}

/// Closed-loop load on one target.
#[derive(Debug, Clone, Serialize)]
pub struct TargetReport {
    pub target: String,
    pub requests: usize,
    pub requests_per_second: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// Requests answered with anything but 200.
    pub errors: usize,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    pub upload_rows: usize,
    pub upload_bytes: usize,
    pub upload_seconds: Vec<f64>,
    pub upload_median_seconds: f64,
    pub upload_transitions_per_second: f64,
    pub connections: usize,
    pub rounds: usize,
    /// Each target's median round.
    pub targets: Vec<TargetReport>,
    /// act throughput / empty-handler throughput.
    pub act_batch1_vs_empty: f64,
    pub act_batch256_vs_empty: f64,
}

/// A tabular upload of `rows` rows: episodes of 100 steps over 1000 states and 10 actions.
pub fn synthetic_jsonl(rows: usize, seed: u64) -> String {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = String::with_capacity(rows * 110);
    let (states, actions, horizon) = (1000u32, 10u32, 100usize);
    let mut s = 0u32;
    for i in 0..rows {
        let (episode, step) = (i / horizon, i % horizon);
        if step == 0 {
            s = rng.gen_range(0..states);
        }
        let a = rng.gen_range(0..actions);
        let s2 = rng.gen_range(0..states);
        let r: f64 = rng.gen();
        let last = step + 1 == horizon || i + 1 == rows;
        out.push_str(&format!(
            "{{\"episode\":{episode},\"step\":{step},\"state\":{s},\"action\":{a},\"reward\":{r:.6},\"next_state\":{s2},\"terminal\":false,\"timeout\":{last}}}\n"
        ));
        s = s2;
    }
    out
}

/// The round with the median throughput.
fn median_round(mut rounds: Vec<TargetReport>) -> TargetReport {
    rounds.sort_by(|a, b| a.requests_per_second.total_cmp(&b.requests_per_second));
    rounds.swap_remove(rounds.len() / 2)
}

pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

async fn closed_loop(
    client: &Client,
    name: &str,
    method: Method,
    path: &str,
    body: Option<String>,
    connections: usize,
    seconds: f64,
) -> TargetReport {
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let tasks: Vec<_> = (0..connections)
        .map(|_| {
            let (client, method, path, body) = (client.clone(), method.clone(), path.to_string(), body.clone());
            tokio::spawn(async move {
                let mut latencies = Vec::new();
                let mut errors = 0;
                let ct = body.as_ref().map(|_| "application/json");
                let bytes = Bytes::from(body.unwrap_or_default());
                while Instant::now() < deadline {
                    let t = Instant::now();
                    match client.send(method.clone(), &path, ct, bytes.clone()).await {
                        Ok(r) if r.status == 200 => latencies.push(t.elapsed().as_secs_f64()),
                        _ => errors += 1,
                    }
                }
                (latencies, errors)
            })
        })
        .collect();
    let start = Instant::now();
    let mut all = Vec::new();
    let mut errors = 0;
    for t in tasks {
        let (l, e) = t.await.expect("load task");
        all.extend(l);
        errors += e;
    }
    let elapsed = start.elapsed().as_secs_f64().max(seconds);
    all.sort_by(f64::total_cmp);
    TargetReport {
        target: name.into(),
        requests: all.len(),
        requests_per_second: all.len() as f64 / elapsed,
        p50_ms: percentile(&all, 0.5) * 1e3,
        p99_ms: percentile(&all, 0.99) * 1e3,
        errors,
    }
}

/// Run the benchmark against a fresh server in a temporary data directory.
pub async fn run(cfg: &LoadBench) -> anyhow::Result<LoadReport> {
    let dir = tempfile_dir()?;
    let mut config = ServeConfig::new(&dir, "127.0.0.1:0");
    config.max_upload_bytes = u64::MAX;
    let app = Application::build(config).await?;
    let client = Client::new(&format!("http://{}", app.local_addr()));
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until(1, async {
        let _ = stop_rx.await;
    }));

    let body = Bytes::from(synthetic_jsonl(cfg.rows, cfg.seed));
    let mut upload_seconds = Vec::new();
    let mut dataset = String::new();
    for _ in 0..cfg.upload_repeats.max(1) {
        let t = Instant::now();
        let r = client
            .send(
                Method::POST,
                "/v1/datasets?name=load&format=jsonl",
                Some("application/x-ndjson"),
                body.clone(),
            )
            .await?;
        upload_seconds.push(t.elapsed().as_secs_f64());
        if r.status != 201 {
            bail!("upload failed: {} {}", r.status, r.text());
        }
        let id = r.json()["id"].as_str().context("upload id")?.to_string();
        if !dataset.is_empty() {
            client.delete(&format!("/v1/datasets/{dataset}")).await?;
        }
        dataset = id;
    }
    let mut sorted = upload_seconds.clone();
    sorted.sort_by(f64::total_cmp);
    let upload_median_seconds = sorted[sorted.len() / 2];

    // A policy to query: BasicRL on a small dataset (the act path does not depend on its size).
    let small = synthetic_jsonl(20_000, cfg.seed + 1);
    let r = client
        .send(
            Method::POST,
            "/v1/datasets?name=act&format=jsonl",
            Some("application/x-ndjson"),
            small,
        )
        .await?;
    let small_id = r.json()["id"].as_str().context("small upload")?.to_string();
    let r = client
        .post_json(
            "/v1/jobs",
            &json!({"dataset_id": small_id, "algorithm": "basic-rl", "seed": cfg.seed}),
        )
        .await?;
    let job = r.json()["id"].as_str().context("job id")?.to_string();
    let policy = loop {
        let j = client.get(&format!("/v1/jobs/{job}")).await?.json();
        match j["status"].as_str() {
            Some("succeeded") => break j["policy_id"].as_str().unwrap_or_default().to_string(),
            Some("failed" | "canceled") => bail!("policy job ended: {j}"),
            _ => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    };
    let act = format!("/v1/policies/{policy}/act");
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let batch: Vec<u32> = (0..256).map(|_| rng.gen_range(0..1000)).collect();
    // Warm the policy cache and the connections.
    client.post_json(&act, &json!({"states": [0]})).await?;
    let (c, s) = (cfg.connections, cfg.seconds);
    let targets = [
        (
            "GET /healthz (empty handler)",
            Method::GET,
            "/healthz".to_string(),
            None,
        ),
        (
            "POST act, batch 1, sample",
            Method::POST,
            act.clone(),
            Some(json!({"states": [batch[0]], "mode": "sample", "seed": 1}).to_string()),
        ),
        (
            "POST act, batch 256, sample",
            Method::POST,
            act.clone(),
            Some(json!({"states": batch, "mode": "sample", "seed": 1}).to_string()),
        ),
    ];
    // Rounds interleave the targets so that drift in the machine's speed hits all of them.
    let mut rounds: Vec<Vec<TargetReport>> = vec![Vec::new(); targets.len()];
    for _ in 0..cfg.rounds.max(1) {
        for (i, (name, method, path, body)) in targets.iter().enumerate() {
            rounds[i].push(closed_loop(&client, name, method.clone(), path, body.clone(), c, s).await);
        }
    }
    let mut medians: Vec<TargetReport> = rounds.into_iter().map(median_round).collect();
    let act256 = medians.pop().expect("three targets");
    let act1 = medians.pop().expect("three targets");
    let empty = medians.pop().expect("three targets");
    let _ = stop_tx.send(());
    server.await??;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(LoadReport {
        upload_rows: cfg.rows,
        upload_bytes: body.len(),
        upload_transitions_per_second: cfg.rows as f64 / upload_median_seconds,
        upload_seconds,
        upload_median_seconds,
        connections: c,
        rounds: cfg.rounds.max(1),
        act_batch1_vs_empty: act1.requests_per_second / empty.requests_per_second,
        act_batch256_vs_empty: act256.requests_per_second / empty.requests_per_second,
        targets: vec![empty, act1, act256],
    })
}

/// A new directory under the system's temporary directory.
pub fn tempfile_dir() -> anyhow::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("bopah-load-{}-{}", std::process::id(), uuid::Uuid::new_v4()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
