//! `bopah keys create|list|revoke`: API keys of `--auth keys`, made and revoked beside a running
//! server (the commands open the database alone, embedded or `--database-url`, which
//! serialises the writes). A new key is printed once: only its HMAC is stored.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use serde_json::json;

use super::{arg_err, on_store, CliError};
use crate::auth::{check_tenant_name, NewKey, Role};
use crate::store::{self, api_keys};

#[derive(Subcommand, Debug)]
pub enum KeysCommand {
    /// Make a key for a tenant (made if new) and print it, once.
    Create(CreateArgs),
    /// The keys (never the keys themselves): id, tenant, role, created, revoked.
    List(ListArgs),
    /// Refuse a key from now on.
    Revoke(RevokeArgs),
}

#[derive(Args, Debug)]
pub(super) struct DataDir {
    /// The server's data directory.
    #[arg(long, env = "BOPAH_DATA_DIR", default_value = "bopah-data")]
    data_dir: PathBuf,
    /// The server's PostgreSQL database, if it runs on one (as `serve --database-url`).
    #[arg(long, env = "BOPAH_DATABASE_URL")]
    database_url: Option<String>,
    /// With `--database-url`: the shared payload directory, which holds the key secret
    /// (default: `--data-dir`).
    #[arg(long, env = "BOPAH_PAYLOAD_DIR")]
    payload_dir: Option<PathBuf>,
}

impl DataDir {
    /// The database, and the directory that holds `auth.secret`.
    pub(super) async fn open(&self) -> Result<(sqlx::AnyPool, PathBuf), CliError> {
        let database = store::Database::from_url(self.database_url.as_deref()).map_err(anyhow::Error::from)?;
        let dir = match (&database, &self.payload_dir) {
            (store::Database::Postgres(_), Some(p)) => p.clone(),
            _ => self.data_dir.clone(),
        };
        let pool = store::open_database(&database, &dir)
            .await
            .map_err(anyhow::Error::from)?;
        Ok((pool, dir))
    }
}

#[derive(Args, Debug)]
pub struct CreateArgs {
    #[arg(long)]
    tenant: String,
    #[arg(long, value_enum, default_value_t = Role::Member)]
    role: Role,
    #[command(flatten)]
    dir: DataDir,
}

#[derive(Args, Debug)]
pub struct ListArgs {
    /// Only this tenant's keys.
    #[arg(long)]
    tenant: Option<String>,
    #[command(flatten)]
    dir: DataDir,
}

#[derive(Args, Debug)]
pub struct RevokeArgs {
    /// The key's id (the 16 hex digits after `bopah_`).
    id: String,
    #[command(flatten)]
    dir: DataDir,
}

pub fn run(command: KeysCommand) -> Result<Option<serde_json::Value>, CliError> {
    on_store(async {
        match command {
            KeysCommand::Create(a) => {
                check_tenant_name(&a.tenant).map_err(|e| arg_err("--tenant", e))?;
                let (pool, dir) = a.dir.open().await?;
                let secret = api_keys::server_secret(&dir).map_err(anyhow::Error::from)?;
                let key = NewKey::generate();
                let row = api_keys::insert(&pool, &a.tenant, a.role, &key, &secret)
                    .await
                    .map_err(anyhow::Error::from)?;
                Ok(Some(
                    json!({"key": key.key, "id": row.id, "tenant": row.tenant, "role": row.role,
                    "created_at": row.created_at,
                    "note": "the key is shown this once; send it as Authorization: Bearer <key>"}),
                ))
            }
            KeysCommand::List(a) => {
                let (pool, _) = a.dir.open().await?;
                let rows = api_keys::list(&pool, a.tenant.as_deref())
                    .await
                    .map_err(anyhow::Error::from)?;
                Ok(Some(json!({ "keys": rows })))
            }
            KeysCommand::Revoke(a) => {
                let (pool, _) = a.dir.open().await?;
                match api_keys::revoke(&pool, &a.id).await.map_err(anyhow::Error::from)? {
                    Some(row) => Ok(Some(json!({ "revoked": row }))),
                    None => Err(arg_err("id", format!("no key {:?}", a.id))),
                }
            }
        }
    })
}
