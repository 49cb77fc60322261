//! The SQLite store (through sqlx) and the payload files beside it. Nothing else in the crate
//! writes SQL. One module per table: [`datasets`], [`jobs`] (the queue) and [`policies`] (with
//! job results, written in one transaction with the job's final status).
//!
//! Layout of the data directory:
//! ```text
//! bopah.db (+ -wal, -shm)   SQLite in WAL mode
//! uploads/                  uploads in flight (uuid.part), removed on any failure
//! datasets/                 accepted uploads, as sent (uuid.jsonl | uuid.csv)
//! policies/                 trained policies (uuid.json, self-describing)
//! checkpoints/              the latest checkpoint of each running continuous job (job-uuid.safetensors)
//! ```

pub mod api_keys;
pub mod datasets;
pub mod files;
pub mod idempotency;
pub mod jobs;
pub mod policies;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::SqlitePool;

/// A store failure: the database or a payload file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    #[error("migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("file {path}: {source}")]
    File {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("corrupt row: {0}")]
    Corrupt(String),
    #[error("the data directory {0} is in use by another bopah process")]
    InUse(PathBuf),
}

/// Attach a path to an I/O error.
pub fn file_error(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::File {
        path: path.to_path_buf(),
        source,
    }
}

/// The database pool and the data directory.
#[derive(Debug, Clone)]
pub struct Store {
    pub pool: SqlitePool,
    pub data_dir: PathBuf,
    /// An exclusive lock on `bopah.lock`, held while any clone lives: a second process on the
    /// same directory would requeue this one's running jobs and delete its files in flight.
    _lock: std::sync::Arc<std::fs::File>,
}

impl Store {
    /// Create the data directory if needed, lock it, open (or create) the database in WAL mode
    /// with foreign keys and a busy timeout, apply the migrations, and clear files left by a
    /// crash.
    pub async fn open(data_dir: &Path) -> Result<Store, StoreError> {
        for sub in ["", "uploads", "datasets", "policies", "checkpoints"] {
            let dir = data_dir.join(sub);
            std::fs::create_dir_all(&dir).map_err(file_error(&dir))?;
        }
        let lock_path = data_dir.join("bopah.lock");
        let lock = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .map_err(file_error(&lock_path))?;
        if lock.try_lock().is_err() {
            return Err(StoreError::InUse(data_dir.to_path_buf()));
        }
        let pool = connect(data_dir).await?;
        let store = Store {
            pool,
            data_dir: data_dir.to_path_buf(),
            _lock: std::sync::Arc::new(lock),
        };
        files::remove_stale_uploads(&store.data_dir.join("uploads"))?;
        store.remove_unreferenced_files().await?;
        Ok(store)
    }

    /// Release the data directory: wait (up to `wait`) until this is the last clone of the
    /// store, then close the pool and drop the lock. Connection tasks of a gracefully stopped
    /// server drop their handle on the state a moment after the server returns, so without
    /// this wait the directory could still read as in use right after a clean stop. Returns
    /// whether the directory was released; if other clones outlive `wait` (a worker past its
    /// grace period), the lock is left to them.
    pub async fn close(self, wait: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + wait;
        while std::sync::Arc::strong_count(&self._lock) > 1 {
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        self.pool.close().await;
        true
    }

    /// Remove payload files no row points to: a crash between writing a file and committing its
    /// row (an upload being registered, a job's success) leaves one behind. Nothing
    /// acknowledged is touched: a file is only acknowledged once its row is committed.
    async fn remove_unreferenced_files(&self) -> Result<(), StoreError> {
        // Checkpoints of jobs that will not run again.
        let live: Vec<String> = sqlx::query_scalar("SELECT id FROM jobs WHERE status IN ('queued', 'running')")
            .fetch_all(&self.pool)
            .await?;
        let full = self.data_dir.join("checkpoints");
        for entry in std::fs::read_dir(&full).map_err(file_error(&full))? {
            let path = entry.map_err(file_error(&full))?.path();
            let stem = path.file_stem().and_then(|n| n.to_str()).unwrap_or_default();
            if path.is_file() && !live.iter().any(|id| id == stem) {
                std::fs::remove_file(&path).map_err(file_error(&path))?;
            }
        }
        for (dir, table) in [("datasets", "datasets"), ("policies", "policies")] {
            let referenced: Vec<String> = sqlx::query_scalar(&format!("SELECT path FROM {table}"))
                .fetch_all(&self.pool)
                .await?;
            let referenced: std::collections::HashSet<String> = referenced.into_iter().collect();
            let full = self.data_dir.join(dir);
            for entry in std::fs::read_dir(&full).map_err(file_error(&full))? {
                let path = entry.map_err(file_error(&full))?.path();
                let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
                if path.is_file() && !referenced.contains(&format!("{dir}/{name}")) {
                    tracing::warn!(path = %path.display(), "removing a payload file no row refers to");
                    std::fs::remove_file(&path).map_err(file_error(&path))?;
                }
            }
        }
        Ok(())
    }

    /// Absolute path of a payload file stored by its relative path.
    pub fn path_of(&self, relative: &str) -> PathBuf {
        self.data_dir.join(relative)
    }
}

/// The database of `data_dir` (made if missing), migrated, in WAL mode with foreign keys and a
/// busy timeout.
async fn connect(data_dir: &Path) -> Result<SqlitePool, StoreError> {
    let db = data_dir.join("bopah.db");
    let options = SqliteConnectOptions::from_str(&format!("sqlite://{}", db.display()))?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .foreign_keys(true)
        .busy_timeout(Duration::from_secs(10));
    let pool = SqlitePoolOptions::new()
        .max_connections(8)
        .connect_with(options)
        .await?;
    sqlx::migrate!("./migrations").run(&pool).await?;
    Ok(pool)
}

/// The database alone, for administration beside a running server (`bopah keys`): no lock on
/// the directory, no recovery, no file clean-up; SQLite serialises the writes.
pub async fn open_database(data_dir: &Path) -> Result<SqlitePool, StoreError> {
    std::fs::create_dir_all(data_dir).map_err(file_error(data_dir))?;
    connect(data_dir).await
}

/// Now, as stored: RFC 3339 in UTC with milliseconds (sorts as text).
pub fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}
