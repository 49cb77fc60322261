//! The service's configuration: one struct filled from `bopah serve` flags, each with a
//! `BOPAH_*` environment variable (a flag wins over the variable).

use std::path::PathBuf;

use crate::data::limits::DatasetLimits;

/// Where the store is and how jobs run: what `bopah serve` and `bopah worker` share.
#[derive(clap::Args, Debug, Clone)]
pub struct QueueConfig {
    /// Data directory: the SQLite database and the payload files (created if missing).
    #[arg(long, env = "BOPAH_DATA_DIR", default_value = "bopah-data")]
    pub data_dir: PathBuf,
    /// A PostgreSQL server instead of the embedded SQLite database (`postgres://user:pass@host/db`,
    /// or `postgres:///db?host=/socket/dir`): many API servers and `bopah worker` processes on
    /// many machines share it, and the payload files go in `--payload-dir`.
    #[arg(long, env = "BOPAH_DATABASE_URL")]
    pub database_url: Option<String>,
    /// With `--database-url`: the directory every server and worker mounts (uploads, policies,
    /// checkpoints, the key secret), e.g. over NFS. Default: `--data-dir`.
    #[arg(long, env = "BOPAH_PAYLOAD_DIR")]
    pub payload_dir: Option<PathBuf>,
    /// Worker tasks running jobs, each on its own blocking thread (default: number of cores;
    /// `serve --workers 0` runs the API alone, beside `bopah worker` processes).
    #[arg(long, env = "BOPAH_WORKERS")]
    pub workers: Option<usize>,
    /// Times a job may be started before a kill during it fails it with code `interrupted`.
    #[arg(long, env = "BOPAH_MAX_ATTEMPTS", default_value_t = 3)]
    pub max_attempts: u32,
    /// Seconds a worker's claim on a job lasts unless renewed (it renews every third of it).
    /// With PostgreSQL, a job whose worker died or was cut off goes back to the queue this long
    /// after its last renewal. Clocks of the machines must agree to well within it.
    #[arg(long, env = "BOPAH_LEASE_SECONDS", default_value_t = 30, value_parser = clap::value_parser!(u64).range(3..=86400))]
    pub lease_seconds: u64,
    /// Seconds a graceful shutdown waits for running jobs to stop and be requeued.
    #[arg(long, env = "BOPAH_SHUTDOWN_GRACE_SECONDS", default_value_t = 10)]
    pub shutdown_grace_seconds: u64,
    /// Log filter in `tracing` EnvFilter syntax (e.g. `info`, `bopah=debug`).
    #[arg(long, env = "BOPAH_LOG", default_value = "info")]
    pub log: String,
}

impl QueueConfig {
    /// Defaults with the given data directory (embedded SQLite).
    pub fn new(data_dir: impl Into<PathBuf>) -> QueueConfig {
        QueueConfig {
            data_dir: data_dir.into(),
            database_url: None,
            payload_dir: None,
            workers: None,
            max_attempts: 3,
            lease_seconds: 30,
            shutdown_grace_seconds: 10,
            log: "info".into(),
        }
    }

    /// The database these settings name.
    pub fn database(&self) -> Result<crate::store::Database, crate::store::StoreError> {
        if self.database_url.is_none() && self.payload_dir.is_some() {
            return Err(crate::store::StoreError::Url(
                "--payload-dir is for a shared store (--database-url); the embedded store keeps its files in --data-dir".into(),
            ));
        }
        crate::store::Database::from_url(self.database_url.as_deref())
    }

    /// Where the payload files are.
    pub fn payload_dir(&self) -> &std::path::Path {
        self.payload_dir.as_deref().unwrap_or(&self.data_dir)
    }

    pub fn lease(&self) -> std::time::Duration {
        std::time::Duration::from_secs(self.lease_seconds)
    }

    pub fn worker_count(&self) -> usize {
        self.workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    }
}

/// `bopah serve` settings.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeConfig {
    /// Address to listen on (host:port; port 0 picks a free one).
    #[arg(long, env = "BOPAH_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: String,
    #[command(flatten)]
    pub queue: QueueConfig,
    /// Largest accepted dataset upload, in bytes (default 1 GiB).
    #[arg(long, env = "BOPAH_MAX_UPLOAD_BYTES", default_value_t = 1 << 30)]
    pub max_upload_bytes: u64,
    /// Most states a tabular dataset may have (declared with `?states=` or implied by an id).
    #[arg(long, env = "BOPAH_MAX_STATES", default_value_t = DatasetLimits::default().max_states as u64, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_states: u64,
    /// Most actions a tabular dataset may have.
    #[arg(long, env = "BOPAH_MAX_ACTIONS", default_value_t = DatasetLimits::default().max_actions as u64, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_actions: u64,
    /// Most state x action pairs of a tabular dataset (each S x A table is 8 bytes a pair).
    #[arg(long, env = "BOPAH_MAX_STATE_ACTION_PAIRS", default_value_t = DatasetLimits::default().max_state_action_pairs as u64, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_state_action_pairs: u64,
    /// Longest observation vector of a continuous dataset.
    #[arg(long, env = "BOPAH_MAX_OBSERVATION_DIM", default_value_t = DatasetLimits::default().max_observation_dim as u64, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_observation_dim: u64,
    /// Longest action vector of a continuous dataset.
    #[arg(long, env = "BOPAH_MAX_ACTION_DIM", default_value_t = DatasetLimits::default().max_action_dim as u64, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_action_dim: u64,
    /// Browser origins allowed to call the API (CORS), e.g. `https://app.example:8443`; repeat
    /// the flag or separate with commas; `*` allows any. None by default: no CORS headers.
    #[arg(long = "cors-origin", env = "BOPAH_CORS_ORIGIN", value_delimiter = ',', value_parser = cors_origin)]
    pub cors_origins: Vec<String>,
    /// `none`: no keys, every request is the `default` tenant's (allowed only on a loopback
    /// address unless `--insecure-no-auth`); `keys`: `Authorization: Bearer KEY`, keys made with
    /// `bopah keys create`.
    #[arg(long, env = "BOPAH_AUTH", value_enum, default_value_t = AuthMode::None)]
    pub auth: AuthMode,
    /// Serve without keys on a non-loopback address anyway: anyone who reaches the port can
    /// read, train on and delete everything.
    #[arg(long, env = "BOPAH_INSECURE_NO_AUTH")]
    pub insecure_no_auth: bool,
    /// Most bytes of uploads each tenant may keep stored (413 `quota_bytes_exceeded` past it).
    #[arg(long, env = "BOPAH_TENANT_MAX_BYTES")]
    pub tenant_max_bytes: Option<u64>,
    /// Most datasets each tenant may keep (429 `quota_datasets_exceeded`).
    #[arg(long, env = "BOPAH_TENANT_MAX_DATASETS")]
    pub tenant_max_datasets: Option<u64>,
    /// Most queued and running jobs each tenant may have at once (429 `quota_active_jobs_exceeded`).
    #[arg(long, env = "BOPAH_TENANT_MAX_ACTIVE_JOBS")]
    pub tenant_max_active_jobs: Option<u64>,
    /// Most training steps one continuous job may ask for (429 `quota_steps_exceeded`).
    #[arg(long, env = "BOPAH_TENANT_MAX_STEPS")]
    pub tenant_max_steps: Option<u64>,
    /// `act` requests per second per key (as many at once); past it 429 `rate_limited`.
    #[arg(long, env = "BOPAH_ACT_RATE")]
    pub act_rate: Option<u32>,
    /// Uploads per minute per key (as many at once); past it 429 `rate_limited`.
    #[arg(long, env = "BOPAH_UPLOAD_RATE")]
    pub upload_rate: Option<u32>,
    /// The tenant whose admin keys read the whole server's `/metrics` (every tenant's counts and
    /// the request metrics); another tenant's admin reads its own counts only.
    #[arg(long, env = "BOPAH_OPERATOR_TENANT", default_value = crate::auth::DEFAULT_TENANT, value_parser = tenant_name)]
    pub operator_tenant: String,
}

fn tenant_name(name: &str) -> Result<String, String> {
    crate::auth::check_tenant_name(name).map(|()| name.to_string())
}

/// What each tenant may hold (every tenant the same; unlimited where unset).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TenantQuotas {
    pub max_bytes: i64,
    pub max_datasets: i64,
    pub max_active_jobs: i64,
    pub max_steps: u64,
}

impl Default for TenantQuotas {
    fn default() -> Self {
        TenantQuotas {
            max_bytes: i64::MAX,
            max_datasets: i64::MAX,
            max_active_jobs: i64::MAX,
            max_steps: u64::MAX,
        }
    }
}

/// A tenant quota, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quota {
    Bytes,
    Datasets,
    ActiveJobs,
    Steps,
}

/// `--auth`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthMode {
    None,
    Keys,
}

/// A CORS origin as the `Origin` header spells it (`scheme://host[:port]`, no path), or `*`.
fn cors_origin(text: &str) -> Result<String, String> {
    let text = text.trim();
    if text == "*" {
        return Ok(text.to_string());
    }
    let rest = text
        .strip_prefix("https://")
        .or_else(|| text.strip_prefix("http://"))
        .ok_or_else(|| format!("'{text}': an origin starts with http:// or https://"))?;
    let valid = !rest.is_empty()
        && rest
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '[' | ']'));
    if valid {
        Ok(text.to_string())
    } else {
        Err(format!("'{text}': an origin is scheme://host[:port], with no path"))
    }
}

impl ServeConfig {
    /// Defaults with the given data directory and listen address (tests, benchmarks).
    pub fn new(data_dir: impl Into<PathBuf>, listen: &str) -> ServeConfig {
        let limits = DatasetLimits::default();
        ServeConfig {
            max_states: limits.max_states as u64,
            max_actions: limits.max_actions as u64,
            max_state_action_pairs: limits.max_state_action_pairs as u64,
            max_observation_dim: limits.max_observation_dim as u64,
            max_action_dim: limits.max_action_dim as u64,
            listen: listen.into(),
            queue: QueueConfig::new(data_dir),
            max_upload_bytes: 1 << 30,
            cors_origins: Vec::new(),
            auth: AuthMode::None,
            insecure_no_auth: false,
            tenant_max_bytes: None,
            tenant_max_datasets: None,
            tenant_max_active_jobs: None,
            tenant_max_steps: None,
            act_rate: None,
            upload_rate: None,
            operator_tenant: crate::auth::DEFAULT_TENANT.into(),
        }
    }

    /// The per-tenant quotas these settings give.
    pub fn quotas(&self) -> TenantQuotas {
        let signed = |n: Option<u64>| n.map_or(i64::MAX, |n| i64::try_from(n).unwrap_or(i64::MAX));
        TenantQuotas {
            max_bytes: signed(self.tenant_max_bytes),
            max_datasets: signed(self.tenant_max_datasets),
            max_active_jobs: signed(self.tenant_max_active_jobs),
            max_steps: self.tenant_max_steps.unwrap_or(u64::MAX),
        }
    }

    /// The dataset limits these settings give.
    pub fn limits(&self) -> DatasetLimits {
        let size = |n: u64| usize::try_from(n).unwrap_or(usize::MAX);
        DatasetLimits {
            max_states: size(self.max_states),
            max_actions: size(self.max_actions),
            max_state_action_pairs: size(self.max_state_action_pairs),
            max_observation_dim: size(self.max_observation_dim),
            max_action_dim: size(self.max_action_dim),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::cors_origin;

    #[test]
    fn cors_origins_are_spelled_as_browsers_send_them() {
        for ok in [
            "*",
            "https://app.example",
            "http://localhost:3000",
            "https://[::1]:8443",
        ] {
            assert_eq!(cors_origin(ok).as_deref(), Ok(ok));
        }
        for bad in [
            "app.example",
            "https://app.example/path",
            "ftp://x",
            "https://",
            "https://a b",
        ] {
            assert!(cors_origin(bad).is_err(), "{bad}");
        }
    }
}
