//! Liveness, metrics and the OpenAPI document.

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use super::auth::Caller;
use super::error::{ApiError, ErrorBody};
use super::metrics::MetricsScope;
use super::AppState;
use crate::auth::Role;
use crate::store;

/// Liveness.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// `ok`.
    pub status: &'static str,
}

/// Liveness: answers without touching the store.
#[utoipa::path(get, path = "/healthz", tag = "system", responses((status = 200, body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health { status: "ok" })
}

/// Prometheus metrics: jobs by status, datasets, request counts and latencies. Under
/// `--auth keys` it needs an admin key. An admin of the operator tenant (`--operator-tenant`,
/// `default` unless set) sees the whole server; another tenant's admin sees its own jobs and
/// datasets only, and no request metrics.
#[utoipa::path(get, path = "/metrics", tag = "system",
    responses(
        (status = 200, description = "Prometheus text format", content_type = "text/plain", body = String),
        (status = 401, body = ErrorBody),
        (status = 403, description = "Not an admin key", body = ErrorBody),
    ))]
pub async fn metrics(State(state): State<AppState>, caller: Caller) -> Result<impl IntoResponse, ApiError> {
    caller.require(Role::Admin, "reading the metrics")?;
    let scope = if caller.tenant == state.operator_tenant {
        MetricsScope::Server
    } else {
        MetricsScope::Tenant(&caller.tenant)
    };
    let tenant = match scope {
        MetricsScope::Server => None,
        MetricsScope::Tenant(t) => Some(t),
    };
    let jobs = store::jobs::count_by_status(&state.store.pool, tenant).await?;
    let datasets = store::datasets::count(&state.store.pool, tenant).await?;
    Ok((
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(&jobs, datasets, scope),
    ))
}

/// This API's OpenAPI 3.1 document (also committed as `openapi/openapi.json`).
#[utoipa::path(get, path = "/openapi.json", tag = "system",
    responses((status = 200, description = "The OpenAPI document", body = Object)))]
pub async fn openapi_json() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], super::openapi_text())
}
