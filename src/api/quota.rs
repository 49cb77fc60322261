//! `GET /v1/quota`: the caller's tenant's quotas (its own, set with `bopah tenants quota`,
//! or the server's `--tenant-max-*` flags) and what it holds against them.

use axum::extract::State;
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use super::auth::Caller;
use super::error::{ApiError, ErrorBody};
use super::AppState;
use crate::store;

/// A tenant's quotas and usage. A limit is `null` where there is none.
#[derive(Debug, Serialize, ToSchema)]
pub struct QuotaView {
    /// The caller's tenant.
    pub tenant: String,
    /// Most bytes of uploads the tenant may keep stored.
    pub max_bytes: Option<i64>,
    /// Most datasets it may keep.
    pub max_datasets: Option<i64>,
    /// Most queued and running jobs at once.
    pub max_active_jobs: Option<i64>,
    /// Most training steps one continuous job may ask for.
    pub max_steps: Option<u64>,
    /// Bytes of uploads it keeps.
    pub bytes: i64,
    /// Datasets it keeps.
    pub datasets: i64,
    /// Its queued and running jobs.
    pub active_jobs: i64,
    /// The limits above that are the tenant's own (the rest are the server's).
    pub own: Vec<&'static str>,
}

/// The caller's quotas and what its tenant holds against them.
#[utoipa::path(get, path = "/v1/quota", tag = "tenant",
    responses((status = 200, body = QuotaView), (status = 401, body = ErrorBody)))]
pub async fn get_quota(State(state): State<AppState>, caller: Caller) -> Result<Json<QuotaView>, ApiError> {
    let pool = &state.store.pool;
    let own = store::tenant_quotas::get(pool, &caller.tenant).await?;
    let limits = own.over(&state.quotas);
    let usage = store::tenant_quotas::usage(pool, &caller.tenant).await?;
    let limit = |n: i64| (n != i64::MAX).then_some(n);
    Ok(Json(QuotaView {
        max_bytes: limit(limits.max_bytes),
        max_datasets: limit(limits.max_datasets),
        max_active_jobs: limit(limits.max_active_jobs),
        max_steps: (limits.max_steps != u64::MAX).then_some(limits.max_steps),
        bytes: usage.bytes,
        datasets: usage.datasets,
        active_jobs: usage.active_jobs,
        own: own.names(),
        tenant: caller.tenant,
    }))
}
