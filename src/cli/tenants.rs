//! `bopah tenants quota|list`: a tenant's own quotas, in place of the server's `--tenant-max-*`
//! flags, set beside a running server (which reads them at each upload and job submission).

use clap::{Args, Subcommand};
use serde_json::json;

use super::keys::DataDir;
use super::{arg_err, on_store, CliError};
use crate::auth::check_tenant_name;
use crate::store::tenant_quotas::{self, QuotaOverrides};

#[derive(Subcommand, Debug)]
pub enum TenantsCommand {
    /// Set a tenant's own quotas (the tenant is made if new). A flag not given keeps the
    /// tenant's value; `default` goes back to the server's flag.
    Quota(QuotaArgs),
    /// Every tenant that has quotas of its own, with them.
    List(ListArgs),
}

/// A quota's new value: a limit, or the server's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Setting {
    Limit(i64),
    ServerDefault,
}

fn setting(text: &str) -> Result<Setting, String> {
    if text == "default" {
        return Ok(Setting::ServerDefault);
    }
    text.parse::<u64>()
        .ok()
        .and_then(|n| i64::try_from(n).ok())
        .map(Setting::Limit)
        .ok_or_else(|| {
            format!(
                "'{text}': a quota is a whole number from 0 to {} or `default`",
                i64::MAX
            )
        })
}

#[derive(Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct QuotaArgs {
    #[arg(long)]
    tenant: String,
    /// Most bytes of uploads the tenant may keep stored.
    #[arg(long, value_parser = setting)]
    max_bytes: Option<Setting>,
    /// Most datasets it may keep.
    #[arg(long, value_parser = setting)]
    max_datasets: Option<Setting>,
    /// Most queued and running jobs at once.
    #[arg(long, value_parser = setting)]
    max_active_jobs: Option<Setting>,
    /// Most training steps one continuous job may ask for.
    #[arg(long, value_parser = setting)]
    max_steps: Option<Setting>,
    #[command(flatten)]
    dir: DataDir,
}

#[derive(Args, Debug)]
pub struct ListArgs {
    #[command(flatten)]
    dir: DataDir,
}

fn apply(current: Option<i64>, new: Option<Setting>) -> Option<i64> {
    match new {
        None => current,
        Some(Setting::Limit(n)) => Some(n),
        Some(Setting::ServerDefault) => None,
    }
}

pub fn run(command: TenantsCommand) -> Result<Option<serde_json::Value>, CliError> {
    on_store(async {
        match command {
            TenantsCommand::Quota(a) => {
                check_tenant_name(&a.tenant).map_err(|e| arg_err("--tenant", e))?;
                let (pool, _) = a.dir.open().await?;
                let current = tenant_quotas::get(&pool, &a.tenant)
                    .await
                    .map_err(anyhow::Error::from)?;
                let quotas = QuotaOverrides {
                    max_bytes: apply(current.max_bytes, a.max_bytes),
                    max_datasets: apply(current.max_datasets, a.max_datasets),
                    max_active_jobs: apply(current.max_active_jobs, a.max_active_jobs),
                    max_steps: apply(current.max_steps, a.max_steps),
                };
                tenant_quotas::set(&pool, &a.tenant, &quotas)
                    .await
                    .map_err(anyhow::Error::from)?;
                Ok(Some(
                    json!({"tenant": a.tenant, "quotas": quotas, "own": quotas.names()}),
                ))
            }
            TenantsCommand::List(a) => {
                let (pool, _) = a.dir.open().await?;
                let rows = tenant_quotas::list(&pool).await.map_err(anyhow::Error::from)?;
                Ok(Some(json!({ "tenants": rows })))
            }
        }
    })
}
