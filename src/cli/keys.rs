//! `bopah keys create|list|revoke`: API keys of `--auth keys`, made and revoked beside a running
//! server (the commands open the database alone; SQLite serialises the writes). A new key is
//! printed once: only its HMAC is stored.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use serde_json::json;

use super::{arg_err, CliError};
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
pub struct DataDir {
    /// The server's data directory.
    #[arg(long, env = "BOPAH_DATA_DIR", default_value = "bopah-data")]
    data_dir: PathBuf,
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
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(anyhow::Error::from)?;
    runtime.block_on(async {
        match command {
            KeysCommand::Create(a) => {
                check_tenant_name(&a.tenant).map_err(|e| arg_err("--tenant", e))?;
                let pool = store::open_database(&a.dir.data_dir)
                    .await
                    .map_err(anyhow::Error::from)?;
                let secret = api_keys::server_secret(&a.dir.data_dir).map_err(anyhow::Error::from)?;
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
                let pool = store::open_database(&a.dir.data_dir)
                    .await
                    .map_err(anyhow::Error::from)?;
                let rows = api_keys::list(&pool, a.tenant.as_deref())
                    .await
                    .map_err(anyhow::Error::from)?;
                Ok(Some(json!({ "keys": rows })))
            }
            KeysCommand::Revoke(a) => {
                let pool = store::open_database(&a.dir.data_dir)
                    .await
                    .map_err(anyhow::Error::from)?;
                match api_keys::revoke(&pool, &a.id).await.map_err(anyhow::Error::from)? {
                    Some(row) => Ok(Some(json!({ "revoked": row }))),
                    None => Err(arg_err("id", format!("no key {:?}", a.id))),
                }
            }
        }
    })
}
