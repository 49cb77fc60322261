//! A tenant's own quotas (`bopah tenants quota`), in place of the server's `--tenant-max-*`
//! flags, one row per tenant that has any. The inserts that check a quota read the tenant's
//! row inside their transaction, after [`super::api_keys::lock_tenant_quotas`], so a change
//! holds from the next insert on, and on PostgreSQL racing inserts see the same limits.

use serde::Serialize;
use sqlx::{Any, AnyPool, Transaction};

use super::{now, StoreError};
use crate::config::TenantQuotas;

/// The quotas a tenant has of its own: `None` keeps the server's value.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, sqlx::FromRow, Serialize)]
pub struct QuotaOverrides {
    pub max_bytes: Option<i64>,
    pub max_datasets: Option<i64>,
    pub max_active_jobs: Option<i64>,
    pub max_steps: Option<i64>,
}

impl QuotaOverrides {
    /// `defaults` (the server's flags) with these in their place.
    pub fn over(&self, defaults: &TenantQuotas) -> TenantQuotas {
        TenantQuotas {
            max_bytes: self.max_bytes.unwrap_or(defaults.max_bytes),
            max_datasets: self.max_datasets.unwrap_or(defaults.max_datasets),
            max_active_jobs: self.max_active_jobs.unwrap_or(defaults.max_active_jobs),
            max_steps: self
                .max_steps
                .map_or(defaults.max_steps, |n| u64::try_from(n).unwrap_or(0)),
        }
    }

    /// The names of the quotas set here.
    pub fn names(&self) -> Vec<&'static str> {
        [
            ("max_bytes", self.max_bytes),
            ("max_datasets", self.max_datasets),
            ("max_active_jobs", self.max_active_jobs),
            ("max_steps", self.max_steps),
        ]
        .into_iter()
        .filter_map(|(name, value)| value.map(|_| name))
        .collect()
    }
}

/// A tenant's row.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow, Serialize)]
pub struct TenantQuotaRow {
    pub tenant: String,
    #[sqlx(flatten)]
    #[serde(flatten)]
    pub quotas: QuotaOverrides,
    pub updated_at: String,
}

/// What a tenant holds against its quotas.
#[derive(Debug, Clone, Copy, PartialEq, Eq, sqlx::FromRow, Serialize)]
pub struct Usage {
    pub bytes: i64,
    pub datasets: i64,
    pub active_jobs: i64,
}

/// Give `tenant` (made if new) these quotas, replacing any it had; a tenant with none set
/// loses its row.
pub async fn set(pool: &AnyPool, tenant: &str, quotas: &QuotaOverrides) -> Result<(), StoreError> {
    let mut tx = pool.begin().await?;
    super::api_keys::lock_tenant_quotas(&mut tx, tenant).await?;
    sqlx::query("INSERT INTO tenants (name, created_at) VALUES ($1, $2) ON CONFLICT (name) DO NOTHING")
        .bind(tenant)
        .bind(now())
        .execute(&mut *tx)
        .await?;
    if quotas.names().is_empty() {
        sqlx::query("DELETE FROM tenant_quotas WHERE tenant = $1")
            .bind(tenant)
            .execute(&mut *tx)
            .await?;
    } else {
        sqlx::query(
            "INSERT INTO tenant_quotas (tenant, max_bytes, max_datasets, max_active_jobs, max_steps, updated_at)
             VALUES ($1, $2, $3, $4, $5, $6)
             ON CONFLICT (tenant) DO UPDATE SET max_bytes = $2, max_datasets = $3, max_active_jobs = $4,
                 max_steps = $5, updated_at = $6",
        )
        .bind(tenant)
        .bind(quotas.max_bytes)
        .bind(quotas.max_datasets)
        .bind(quotas.max_active_jobs)
        .bind(quotas.max_steps)
        .bind(now())
        .execute(&mut *tx)
        .await?;
    }
    tx.commit().await?;
    Ok(())
}

/// The quotas `tenant` has of its own (all `None` if it has none).
pub async fn get(pool: &AnyPool, tenant: &str) -> Result<QuotaOverrides, StoreError> {
    let mut conn = pool.acquire().await?;
    get_on(&mut conn, tenant).await
}

async fn get_on(conn: &mut sqlx::AnyConnection, tenant: &str) -> Result<QuotaOverrides, StoreError> {
    let row: Option<QuotaOverrides> = sqlx::query_as(
        "SELECT max_bytes, max_datasets, max_active_jobs, max_steps FROM tenant_quotas WHERE tenant = $1",
    )
    .bind(tenant)
    .fetch_optional(&mut *conn)
    .await?;
    Ok(row.unwrap_or_default())
}

/// Every tenant's own quotas, by tenant name.
pub async fn list(pool: &AnyPool) -> Result<Vec<TenantQuotaRow>, StoreError> {
    Ok(sqlx::query_as("SELECT * FROM tenant_quotas ORDER BY tenant")
        .fetch_all(pool)
        .await?)
}

/// The quotas that hold for `tenant` inside `tx`: its own where set, `defaults` elsewhere.
pub async fn effective_in(
    tx: &mut Transaction<'_, Any>,
    tenant: &str,
    defaults: &TenantQuotas,
) -> Result<TenantQuotas, StoreError> {
    Ok(get_on(&mut *tx, tenant).await?.over(defaults))
}

/// The quotas that hold for `tenant` now.
pub async fn effective(pool: &AnyPool, tenant: &str, defaults: &TenantQuotas) -> Result<TenantQuotas, StoreError> {
    Ok(get(pool, tenant).await?.over(defaults))
}

/// The bytes and datasets `tenant` keeps and its queued and running jobs.
pub async fn usage(pool: &AnyPool, tenant: &str) -> Result<Usage, StoreError> {
    Ok(sqlx::query_as(
        "SELECT (SELECT CAST(COALESCE(SUM(bytes), 0) AS BIGINT) FROM datasets WHERE tenant = $1) AS bytes,
                (SELECT COUNT(*) FROM datasets WHERE tenant = $1) AS datasets,
                (SELECT COUNT(*) FROM jobs WHERE tenant = $1 AND status IN ('queued', 'running')) AS active_jobs",
    )
    .bind(tenant)
    .fetch_one(pool)
    .await?)
}
