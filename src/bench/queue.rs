//! The queue's benchmark (`bopah bench queue`), on the embedded SQLite store and, given
//! `--database-url`, on PostgreSQL (a scratch database made on that server and dropped after),
//! with 1, 4 and 16 workers:
//! - claims per second: `J` queued jobs, `W` tasks each claiming the next job and writing its
//!   final status (one `UPDATE ... RETURNING` and one `UPDATE` per job, as a worker does) until
//!   the queue is empty;
//! - end-to-end latency of a trivial job: `K` jobs submitted one after another (BasicRL on a
//!   10-row dataset of 2 states), each timed from its `POST /v1/jobs` to the poll that first
//!   sees it `succeeded` (polled every 2 ms). On SQLite the server runs the `W` workers; on
//!   PostgreSQL the server runs none (`serve --workers 0`) and the `W` workers run as a
//!   separate worker runtime (`bopah worker`, in this process but with its own store and
//!   queue), so the job crosses from one to the other through the database and its
//!   notification, as between machines.
//!
//! Rounds interleave the settings; each figure is the median over rounds.

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use hyper::http::Method;
use serde::Serialize;
use serde_json::json;
use sqlx::{Connection, Executor};

use super::load::percentile;
use crate::app::Application;
use crate::config::ServeConfig;
use crate::http_client::Client;
use crate::store::{self, Database, Store};
use crate::vocabulary::{Algorithm, ErrorCode, JobStatus};

/// Settings of one run.
#[derive(Debug, Clone)]
pub struct QueueBench {
    pub workers: Vec<usize>,
    /// Jobs claimed per claims round.
    pub jobs: usize,
    /// Jobs timed end to end per latency round.
    pub latency_jobs: usize,
    pub rounds: usize,
    /// A PostgreSQL server whose role may `CREATE DATABASE` (none: SQLite only).
    pub database_url: Option<String>,
    pub seed: u64,
}

/// One backend at one worker count.
#[derive(Debug, Clone, Serialize)]
pub struct QueueFigure {
    pub backend: String,
    pub workers: usize,
    /// Median over rounds.
    pub claims_per_second: f64,
    pub latency_p50_ms: f64,
    pub latency_p95_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct QueueReport {
    pub jobs: usize,
    pub latency_jobs: usize,
    pub rounds: usize,
    pub figures: Vec<QueueFigure>,
}

/// A scratch database on the server of an admin URL, dropped by [`Scratch::drop_database`].
pub struct Scratch {
    admin: String,
    name: String,
    pub url: String,
}

impl Scratch {
    pub async fn make(admin: &str, seed: u64, tag: &str) -> anyhow::Result<Scratch> {
        let name = format!("bopah_bench_{tag}_{seed}_{}", uuid::Uuid::new_v4().simple());
        let mut conn = sqlx::PgConnection::connect(admin)
            .await
            .context("connecting to --database-url")?;
        conn.execute(format!("CREATE DATABASE {name}").as_str())
            .await
            .context("CREATE DATABASE (the role of --database-url must be allowed to)")?;
        conn.close().await.ok();
        let (base, query) = match admin.split_once('?') {
            Some((b, q)) => (b, format!("?{q}")),
            None => (admin, String::new()),
        };
        let scheme = base.find("://").map_or(0, |i| i + 3);
        let root = base[scheme..].find('/').map_or(base, |i| &base[..scheme + i]);
        Ok(Scratch {
            admin: admin.to_string(),
            url: format!("{root}/{name}{query}"),
            name,
        })
    }

    pub async fn drop_database(self) {
        if let Ok(mut conn) = sqlx::PgConnection::connect(&self.admin).await {
            let _ = conn
                .execute(format!("DROP DATABASE IF EXISTS {} WITH (FORCE)", self.name).as_str())
                .await;
        }
    }
}

/// A directory of its own, removed when dropped.
struct ScratchDir(std::path::PathBuf);

impl ScratchDir {
    fn path(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A fresh store of `backend`: (database, payload directory, scratch database to drop).
async fn fresh(cfg: &QueueBench, postgres: bool, tag: &str) -> anyhow::Result<(Database, ScratchDir, Option<Scratch>)> {
    let dir = ScratchDir(super::load::tempfile_dir()?);
    if !postgres {
        return Ok((Database::Embedded, dir, None));
    }
    let admin = cfg.database_url.as_deref().context("no --database-url")?;
    let scratch = Scratch::make(admin, cfg.seed, tag).await?;
    Ok((Database::Postgres(scratch.url.clone()), dir, Some(scratch)))
}

/// Claims per second of `workers` claimers over `jobs` queued jobs.
async fn claims_per_second(cfg: &QueueBench, postgres: bool, workers: usize) -> anyhow::Result<f64> {
    let (database, dir, scratch) = fresh(cfg, postgres, "claims").await?;
    let store = Store::open_with(&database, dir.path()).await?;
    let dataset = store::datasets::DatasetRow {
        id: "d".into(),
        name: "bench".into(),
        kind: crate::vocabulary::DatasetKind::Tabular,
        format: "jsonl".into(),
        episodes: 1,
        transitions: 1,
        states: 2,
        actions: 2,
        bytes: 1,
        sha256: "0".repeat(64),
        path: "datasets/d.jsonl".into(),
        summary: "{}".into(),
        created_at: store::now(),
        observation_dim: None,
        action_dim: None,
        tenant: "default".into(),
    };
    store::datasets::insert(&store.pool, &dataset, &Default::default(), None).await?;
    for i in 0..cfg.jobs {
        let id = format!("job-{i}");
        let job = store::jobs::NewJob {
            id: &id,
            dataset_id: "d",
            algorithm: Algorithm::BasicRl,
            params: "{}",
            seed: 0,
            spec: None,
            tenant: "default",
        };
        store::jobs::insert(&store.pool, job, &Default::default(), None).await?;
    }
    let start = Instant::now();
    let tasks: Vec<_> = (0..workers)
        .map(|w| {
            let store = store.clone();
            tokio::spawn(async move {
                let name = format!("bench:{w}");
                let mut done = 0usize;
                while let Some(job) =
                    store::jobs::claim_next(&store.pool, store.backend, &name, Duration::from_secs(60)).await?
                {
                    let token = job.lease_token.unwrap_or_default();
                    store::jobs::finish_unsuccessfully(
                        &store.pool,
                        &job.id,
                        &token,
                        JobStatus::Failed,
                        ErrorCode::Internal,
                        "bench",
                    )
                    .await?;
                    done += 1;
                }
                Ok::<usize, store::StoreError>(done)
            })
        })
        .collect();
    let mut claimed = 0;
    for t in tasks {
        claimed += t.await??;
    }
    let seconds = start.elapsed().as_secs_f64();
    if claimed != cfg.jobs {
        bail!("claimed {claimed} of {} jobs", cfg.jobs);
    }
    store.pool.close().await;
    drop(store);
    if let Some(s) = scratch {
        s.drop_database().await;
    }
    Ok(claimed as f64 / seconds)
}

/// Submit-to-succeeded latencies (ms) of `latency_jobs` trivial jobs, one after another, on a
/// server with `workers` worker tasks.
async fn latencies(cfg: &QueueBench, postgres: bool, workers: usize) -> anyhow::Result<Vec<f64>> {
    let (database, dir, scratch) = fresh(cfg, postgres, "latency").await?;
    let mut config = ServeConfig::new(dir.path(), "127.0.0.1:0");
    if let Database::Postgres(url) = &database {
        config.queue.database_url = Some(url.clone());
        config.queue.payload_dir = Some(dir.path().to_path_buf());
    }
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let mut worker_config = config.queue.clone();
    worker_config.workers = Some(workers);
    let app = Application::build(config).await?;
    let client = Client::new(&format!("http://{}", app.local_addr()));
    let (server, separate) = match database {
        Database::Embedded => (tokio::spawn(app.run_until(workers, stopped(stop_rx))), None),
        Database::Postgres(_) => {
            let separate = tokio::spawn(crate::app::run_workers(worker_config, stopped(stop_rx.clone())));
            (tokio::spawn(app.run_until(0, stopped(stop_rx))), Some(separate))
        }
    };
    let rows: String = (0..10)
        .map(|t| {
            json!({"episode": 0, "step": t, "state": t % 2, "action": t % 2, "reward": 1.0,
                   "next_state": (t + 1) % 2, "terminal": false, "timeout": t == 9})
            .to_string()
                + "\n"
        })
        .collect();
    let r = client
        .send(
            Method::POST,
            "/v1/datasets?name=queue&format=jsonl",
            Some("application/x-ndjson"),
            rows,
        )
        .await?;
    if r.status != 201 {
        bail!("upload failed: {} {}", r.status, r.text());
    }
    let dataset = r.json()["id"].as_str().context("dataset id")?.to_string();
    let mut out = Vec::new();
    for i in 0..cfg.latency_jobs {
        let body = json!({"dataset_id": dataset, "algorithm": "basic-rl", "seed": cfg.seed + i as u64});
        let start = Instant::now();
        let r = client.post_json("/v1/jobs", &body).await?;
        if r.status != 202 {
            bail!("submission failed: {} {}", r.status, r.text());
        }
        let id = r.json()["id"].as_str().context("job id")?.to_string();
        loop {
            let j = client.get(&format!("/v1/jobs/{id}")).await?.json();
            match j["status"].as_str() {
                Some("succeeded") => break,
                Some("queued" | "running") => tokio::time::sleep(Duration::from_millis(2)).await,
                _ => bail!("the trivial job did not succeed: {j}"),
            }
            if start.elapsed() > Duration::from_secs(60) {
                bail!("the trivial job took over a minute: {j}");
            }
        }
        out.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let _ = stop_tx.send(true);
    server.await??;
    if let Some(w) = separate {
        w.await??;
    }
    if let Some(s) = scratch {
        s.drop_database().await;
    }
    Ok(out)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub async fn run(cfg: &QueueBench) -> anyhow::Result<QueueReport> {
    let backends: Vec<bool> = if cfg.database_url.is_some() {
        vec![false, true]
    } else {
        vec![false]
    };
    let settings: Vec<(bool, usize)> = backends
        .iter()
        .flat_map(|&pg| cfg.workers.iter().map(move |&w| (pg, w)))
        .collect();
    let mut claims = vec![Vec::new(); settings.len()];
    let mut p50 = vec![Vec::new(); settings.len()];
    let mut p95 = vec![Vec::new(); settings.len()];
    for _ in 0..cfg.rounds.max(1) {
        for (i, &(pg, w)) in settings.iter().enumerate() {
            claims[i].push(claims_per_second(cfg, pg, w).await?);
            let mut l = latencies(cfg, pg, w).await?;
            l.sort_by(f64::total_cmp);
            p50[i].push(percentile(&l, 0.5));
            p95[i].push(percentile(&l, 0.95));
        }
    }
    let figures = settings
        .iter()
        .enumerate()
        .map(|(i, &(pg, w))| QueueFigure {
            backend: if pg { "postgres" } else { "sqlite" }.into(),
            workers: w,
            claims_per_second: median(claims[i].clone()),
            latency_p50_ms: median(p50[i].clone()),
            latency_p95_ms: median(p95[i].clone()),
        })
        .collect();
    Ok(QueueReport {
        jobs: cfg.jobs,
        latency_jobs: cfg.latency_jobs,
        rounds: cfg.rounds,
        figures,
    })
}
