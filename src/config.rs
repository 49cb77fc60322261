//! The service's configuration: one struct filled from `bopah serve` flags, each with a
//! `BOPAH_*` environment variable (a flag wins over the variable).

use std::path::PathBuf;

/// `bopah serve` settings.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeConfig {
    /// Address to listen on (host:port; port 0 picks a free one).
    #[arg(long, env = "BOPAH_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: String,
    /// Data directory: the SQLite database and the payload files (created if missing).
    #[arg(long, env = "BOPAH_DATA_DIR", default_value = "bopah-data")]
    pub data_dir: PathBuf,
    /// Worker tasks running jobs, each on its own blocking thread (default: number of cores).
    #[arg(long, env = "BOPAH_WORKERS")]
    pub workers: Option<usize>,
    /// Largest accepted dataset upload, in bytes (default 1 GiB).
    #[arg(long, env = "BOPAH_MAX_UPLOAD_BYTES", default_value_t = 1 << 30)]
    pub max_upload_bytes: u64,
    /// Times a job may be started before a kill during it fails it with code `interrupted`.
    #[arg(long, env = "BOPAH_MAX_ATTEMPTS", default_value_t = 3)]
    pub max_attempts: u32,
    /// Seconds a graceful shutdown waits for running jobs to stop and be requeued.
    #[arg(long, env = "BOPAH_SHUTDOWN_GRACE_SECONDS", default_value_t = 10)]
    pub shutdown_grace_seconds: u64,
    /// Log filter in `tracing` EnvFilter syntax (e.g. `info`, `bopah=debug`).
    #[arg(long, env = "BOPAH_LOG", default_value = "info")]
    pub log: String,
}

impl ServeConfig {
    /// Defaults with the given data directory and listen address (tests, benchmarks).
    pub fn new(data_dir: impl Into<PathBuf>, listen: &str) -> ServeConfig {
        ServeConfig {
            listen: listen.into(),
            data_dir: data_dir.into(),
            workers: None,
            max_upload_bytes: 1 << 30,
            max_attempts: 3,
            shutdown_grace_seconds: 10,
            log: "info".into(),
        }
    }

    pub fn worker_count(&self) -> usize {
        self.workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    }
}
