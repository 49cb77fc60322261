//! The database (through sqlx) and the payload files beside it. Nothing else in the crate
//! writes SQL. One module per table: [`datasets`], [`jobs`] (the queue) and [`policies`] (with
//! job results, written in one transaction with the job's final status).
//!
//! Two backends run the same statements through sqlx's `Any` driver (placeholders `$1`, which
//! both take): the embedded SQLite database in the data directory (the default, one process,
//! which locks the directory), or a PostgreSQL server shared by API servers and worker
//! processes on many machines ([`Backend::Postgres`]), whose payload files live in a directory
//! they all mount (`--payload-dir`). Each backend has its own migrations (`migrations/` and
//! `migrations/postgres/`); the few statements that differ are chosen by [`Store::backend`].
//!
//! Layout of the data (or payload) directory:
//! ```text
//! bopah.db (+ -wal, -shm)   SQLite in WAL mode (embedded mode only)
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
pub mod tenant_quotas;

use std::path::{Path, PathBuf};
use std::time::Duration;

use sqlx::any::AnyPoolOptions;
use sqlx::{AnyPool, Executor};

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
    #[error("database url: {0}")]
    Url(String),
}

/// Which database holds the rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// `DATA_DIR/bopah.db`, one process.
    Sqlite,
    /// A PostgreSQL server, shared by many processes.
    Postgres,
}

/// Where a store's database is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Database {
    /// SQLite in the data directory (the default).
    Embedded,
    /// A `postgres://` (or `postgresql://`) URL.
    Postgres(String),
}

impl Database {
    /// The database a `--database-url` names (none: the embedded one).
    pub fn from_url(url: Option<&str>) -> Result<Database, StoreError> {
        match url {
            None => Ok(Database::Embedded),
            Some(u) if u.starts_with("postgres://") || u.starts_with("postgresql://") => {
                Ok(Database::Postgres(u.to_string()))
            }
            Some(u) => Err(StoreError::Url(format!(
                "'{}' is not a postgres:// URL (the embedded SQLite database needs no URL; it lives in the data directory)",
                redact_url(u)
            ))),
        }
    }
}

/// A database URL with its password, if any, replaced by `***` (for logs and errors).
pub fn redact_url(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(scheme), Some(at)) if at > scheme => {
            let credentials = &url[scheme + 3..at];
            match credentials.find(':') {
                Some(colon) => format!("{}{}:***{}", &url[..scheme + 3], &credentials[..colon], &url[at..]),
                None => url.to_string(),
            }
        }
        _ => url.to_string(),
    }
}

/// Attach a path to an I/O error.
pub fn file_error(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::File {
        path: path.to_path_buf(),
        source,
    }
}

/// How old a file no row refers to must be before a process on a shared payload directory
/// removes it: younger ones may be another process's upload or policy about to be committed.
pub const SHARED_STALE_AGE: Duration = Duration::from_secs(3600);

/// The database pool and the data (payload) directory.
#[derive(Debug, Clone)]
pub struct Store {
    pub pool: AnyPool,
    pub backend: Backend,
    /// The PostgreSQL URL of a shared store (for its notification listener).
    pub database_url: Option<String>,
    pub data_dir: PathBuf,
    /// Embedded mode: an exclusive lock on `bopah.lock`, held while any clone lives (a second
    /// process on the same directory would requeue this one's running jobs and delete its
    /// files in flight). Shared mode holds none; the count of clones still tells [`Store::close`]
    /// when it is the last.
    _lock: std::sync::Arc<Option<std::fs::File>>,
}

impl Store {
    /// Create the data directory if needed, lock it, open (or create) the database in WAL mode
    /// with foreign keys and a busy timeout, apply the migrations, and clear files left by a
    /// crash.
    pub async fn open(data_dir: &Path) -> Result<Store, StoreError> {
        make_payload_dirs(data_dir)?;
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
        let pool = connect_sqlite(data_dir).await?;
        let store = Store {
            pool,
            backend: Backend::Sqlite,
            database_url: None,
            data_dir: data_dir.to_path_buf(),
            _lock: std::sync::Arc::new(Some(lock)),
        };
        files::remove_stale_uploads(&store.data_dir.join("uploads"), Duration::ZERO)?;
        store.remove_unreferenced_files(Duration::ZERO).await?;
        Ok(store)
    }

    /// Open the store `database` names, with its payload files in `payload_dir`: the embedded
    /// SQLite database ([`Store::open`]), or a PostgreSQL server (migrated) shared with other
    /// processes. A shared store takes no lock, leaves running jobs to their leases
    /// ([`jobs::recover_expired`]) and removes only files no row refers to that are older than
    /// [`SHARED_STALE_AGE`].
    pub async fn open_with(database: &Database, payload_dir: &Path) -> Result<Store, StoreError> {
        let url = match database {
            Database::Embedded => return Store::open(payload_dir).await,
            Database::Postgres(url) => url,
        };
        make_payload_dirs(payload_dir)?;
        let pool = connect_postgres(url).await?;
        let store = Store {
            pool,
            backend: Backend::Postgres,
            database_url: Some(url.clone()),
            data_dir: payload_dir.to_path_buf(),
            _lock: std::sync::Arc::new(None),
        };
        files::remove_stale_uploads(&store.data_dir.join("uploads"), SHARED_STALE_AGE)?;
        store.remove_unreferenced_files(SHARED_STALE_AGE).await?;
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
    /// Only files at least `min_age` old are touched.
    async fn remove_unreferenced_files(&self, min_age: Duration) -> Result<(), StoreError> {
        // Checkpoints of jobs that will not run again.
        let live: Vec<String> = sqlx::query_scalar("SELECT id FROM jobs WHERE status IN ('queued', 'running')")
            .fetch_all(&self.pool)
            .await?;
        let full = self.data_dir.join("checkpoints");
        for entry in std::fs::read_dir(&full).map_err(file_error(&full))? {
            let path = entry.map_err(file_error(&full))?.path();
            let stem = path.file_stem().and_then(|n| n.to_str()).unwrap_or_default();
            if path.is_file() && !live.iter().any(|id| id == stem) && files::is_older(&path, min_age) {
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
                if path.is_file() && !referenced.contains(&format!("{dir}/{name}")) && files::is_older(&path, min_age) {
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

fn make_payload_dirs(dir: &Path) -> Result<(), StoreError> {
    for sub in ["", "uploads", "datasets", "policies", "checkpoints"] {
        let dir = dir.join(sub);
        std::fs::create_dir_all(&dir).map_err(file_error(&dir))?;
    }
    Ok(())
}

/// The SQLite database of `data_dir` (made if missing), migrated, in WAL mode with foreign keys
/// and a busy timeout.
async fn connect_sqlite(data_dir: &Path) -> Result<AnyPool, StoreError> {
    sqlx::any::install_default_drivers();
    let db = data_dir.join("bopah.db");
    let pool = AnyPoolOptions::new()
        .max_connections(8)
        .after_connect(|conn, _meta| {
            Box::pin(async move {
                for pragma in [
                    "PRAGMA journal_mode = WAL",
                    "PRAGMA synchronous = FULL",
                    "PRAGMA foreign_keys = ON",
                    "PRAGMA busy_timeout = 10000",
                ] {
                    conn.execute(pragma).await?;
                }
                Ok(())
            })
        })
        .connect(&format!("sqlite://{}?mode=rwc", db.display()))
        .await?;
    sqlx::migrate!("./migrations").run(&pool).await?;
    Ok(pool)
}

/// How long a PostgreSQL session may sit idle inside a transaction before the server ends it
/// (`idle_in_transaction_session_timeout`). Every transaction here runs its statements back to
/// back, so an idle one belongs to a process that was stopped or cut off in the middle of it
/// (a worker paused between storing its result and committing). Its row locks would otherwise
/// hold every other process's lease recovery, and the job, until it came back.
pub const IDLE_TRANSACTION_TIMEOUT: Duration = Duration::from_secs(10);

/// A pool on the PostgreSQL server at `url`, migrated (sqlx serialises concurrent migrators
/// with an advisory lock, so many processes may start at once).
async fn connect_postgres(url: &str) -> Result<AnyPool, StoreError> {
    sqlx::any::install_default_drivers();
    let pool = AnyPoolOptions::new()
        .max_connections(8)
        .acquire_timeout(Duration::from_secs(30))
        .after_connect(|conn, _| {
            Box::pin(async move {
                let ms = IDLE_TRANSACTION_TIMEOUT.as_millis();
                conn.execute(format!("SET idle_in_transaction_session_timeout = {ms}").as_str())
                    .await?;
                Ok(())
            })
        })
        .connect(url)
        .await?;
    sqlx::migrate!("./migrations/postgres").run(&pool).await?;
    Ok(pool)
}

/// The database alone, for administration beside a running server (`bopah keys`): no lock on
/// the directory, no recovery, no file clean-up; the database serialises the writes.
pub async fn open_database(database: &Database, data_dir: &Path) -> Result<AnyPool, StoreError> {
    match database {
        Database::Embedded => {
            std::fs::create_dir_all(data_dir).map_err(file_error(data_dir))?;
            connect_sqlite(data_dir).await
        }
        Database::Postgres(url) => connect_postgres(url).await,
    }
}

/// Now, as stored: RFC 3339 in UTC with milliseconds (sorts as text).
pub fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}
