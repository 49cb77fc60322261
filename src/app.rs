//! Start-up and shutdown of the service: open the store (migrations, WAL), recover jobs a
//! killed process left running, bind the listener, start the workers, serve until a shutdown
//! signal, then stop the workers (running jobs are requeued). [`run_workers`] is the same
//! without the API: `bopah worker` beside API servers on a shared PostgreSQL store.

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Context;
use tokio::net::TcpListener;

use crate::api::auth::Authentication;
use crate::api::{self, AppState};
use crate::config::{AuthMode, QueueConfig, ServeConfig};
use crate::jobs::{self, JobQueue};
use crate::store::{self, Store};

/// A built, not yet serving, application.
pub struct Application {
    listener: TcpListener,
    state: AppState,
    config: ServeConfig,
    /// What recovery did at start-up.
    pub recovery: store::jobs::Recovery,
}

impl Application {
    /// Open the store, recover interrupted jobs and bind the listener.
    pub async fn build(config: ServeConfig) -> anyhow::Result<Application> {
        let (store, recovery) = open_and_recover(&config.queue).await?;
        let listener = TcpListener::bind(&config.listen)
            .await
            .with_context(|| format!("binding {}", config.listen))?;
        let authentication = match config.auth {
            AuthMode::Keys => Authentication::Keys {
                server_secret: store::api_keys::server_secret(&store.data_dir)?,
            },
            AuthMode::None => {
                let addr = listener.local_addr()?;
                if !addr.ip().is_loopback() && !config.insecure_no_auth {
                    anyhow::bail!(
                        "refusing to serve without API keys on {addr}, which is not a loopback address: \
                         anyone who reaches it could read, train on and delete every dataset. Use --auth keys \
                         (keys from `bopah keys create`), listen on 127.0.0.1, or pass --insecure-no-auth"
                    );
                }
                Authentication::None
            }
        };
        let queue = JobQueue::with_lease(store.clone(), config.queue.lease());
        let state = AppState::new(store, queue, &config, authentication);
        Ok(Application {
            listener,
            state,
            config,
            recovery,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr().expect("a bound listener has an address")
    }

    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Serve with `workers` worker tasks until `shutdown` resolves; then stop taking jobs,
    /// requeue the running ones, wait (up to the grace period) for the workers, and release the
    /// data directory: once this returns, another server may open it.
    pub async fn run_until(
        self,
        workers: usize,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        let queue = self.state.queue.clone();
        let store = self.state.store.clone();
        let handles = start_workers(&queue, &self.config.queue, workers);
        tracing::info!(addr = %self.local_addr(), workers, data_dir = %store.data_dir.display(), "serving");
        let q = queue.clone();
        let pruning = spawn_rate_limit_pruning(self.state.rate_layers.clone());
        axum::serve(self.listener, api::router(self.state))
            .with_graceful_shutdown(async move {
                shutdown.await;
                tracing::info!("shutting down: no new jobs; running ones are requeued");
                q.begin_shutdown();
            })
            .await?;
        pruning.abort();
        stop_workers(queue, store, handles, &self.config.queue).await;
        Ok(())
    }

    /// Serve with the configured worker count until SIGINT or SIGTERM.
    pub async fn run_until_signal(self) -> anyhow::Result<()> {
        let workers = self.config.queue.worker_count();
        self.run_until(workers, shutdown_signal()).await
    }
}

/// Every [`api::rate_limits::PRUNE_EVERY`], forget the rate limits' idle callers.
fn spawn_rate_limit_pruning(layers: api::rate_limits::RateLayers) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut every = tokio::time::interval(api::rate_limits::PRUNE_EVERY);
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            every.tick().await;
            layers.prune();
        }
    })
}

/// Open the store the settings name and recover the jobs a stopped process left running: on
/// the embedded store every one (the directory lock proves its process gone), on a shared one
/// those whose lease has expired.
async fn open_and_recover(config: &QueueConfig) -> anyhow::Result<(Store, store::jobs::Recovery)> {
    let database = config.database()?;
    let store = Store::open_with(&database, config.payload_dir())
        .await
        .with_context(|| match &database {
            store::Database::Embedded => format!("opening the data directory {}", config.data_dir.display()),
            store::Database::Postgres(url) => format!(
                "opening the database {} with the payload directory {}",
                store::redact_url(url),
                config.payload_dir().display()
            ),
        })?;
    let expired_before = match store.backend {
        store::Backend::Sqlite => None,
        store::Backend::Postgres => Some(store::now()),
    };
    let recovery =
        store::jobs::recover_interrupted(&store.pool, config.max_attempts as i64, expired_before.as_deref()).await?;
    if !recovery.requeued.is_empty() || !recovery.failed.is_empty() {
        tracing::warn!(requeued = ?recovery.requeued, failed = ?recovery.failed, "recovered jobs of a stopped process");
    }
    Ok((store, recovery))
}

/// The worker tasks and, on a shared store, the recovery of expired leases and the listener
/// that wakes the workers when another process enqueues a job.
fn start_workers(
    queue: &std::sync::Arc<JobQueue>,
    config: &QueueConfig,
    workers: usize,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut handles = jobs::spawn_workers(queue, workers);
    if queue.store.backend == store::Backend::Postgres {
        handles.push(jobs::spawn_lease_recovery(queue, config.max_attempts as i64));
        if workers > 0 {
            handles.extend(jobs::spawn_queue_listener(queue));
        }
    }
    handles
}

/// Stop claiming, requeue the running jobs, wait (up to the grace period) for the workers, and
/// release the store.
async fn stop_workers(
    queue: std::sync::Arc<JobQueue>,
    store: Store,
    handles: Vec<tokio::task::JoinHandle<()>>,
    config: &QueueConfig,
) {
    queue.begin_shutdown();
    let grace = Duration::from_secs(config.shutdown_grace_seconds);
    let deadline = tokio::time::Instant::now() + grace;
    if tokio::time::timeout_at(deadline, futures_util::future::join_all(handles))
        .await
        .is_err()
    {
        tracing::warn!("workers did not stop within the grace period; recovery will requeue their jobs");
    }
    drop(queue);
    // One grace period for both, the workers and then the last handles on the store (at
    // least a second for the latter: connection tasks drop theirs just after the server).
    let left = deadline
        .saturating_duration_since(tokio::time::Instant::now())
        .max(Duration::from_secs(1));
    if !store.close(left).await {
        tracing::warn!(
            "the store is still held after the grace period; the data directory stays locked until it is dropped"
        );
    }
}

/// `bopah worker`: run `config.workers` worker tasks (and the recovery of expired leases) on a
/// shared PostgreSQL store, with no API, until `shutdown` resolves; running jobs are then
/// requeued for another worker.
pub async fn run_workers(
    config: QueueConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    if config.database_url.is_none() {
        anyhow::bail!(
            "bopah worker needs --database-url postgres://...: the embedded SQLite store belongs to the one \
             `bopah serve` process that locks its data directory, whose own workers run its jobs"
        );
    }
    let (store, _) = open_and_recover(&config).await?;
    let queue = JobQueue::with_lease(store.clone(), config.lease());
    let workers = config.worker_count();
    let handles = start_workers(&queue, &config, workers);
    tracing::info!(workers, payload_dir = %store.data_dir.display(), worker = %queue.worker_name(), "working");
    shutdown.await;
    tracing::info!("shutting down: no new jobs; running ones are requeued");
    stop_workers(queue, store, handles, &config).await;
    Ok(())
}

/// SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
