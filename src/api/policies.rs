//! `/v1/policies`: a trained policy's metadata, its self-describing file, and batched action
//! queries (sample / greedy / distribution, each with `log pi(a|s)`). Policies are immutable,
//! so they are read from their file once and kept in memory.

use std::collections::HashMap;
use std::sync::{Arc, RwLock};

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::IntoResponse;
use axum::Json;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::Value;
use utoipa::ToSchema;

use super::body::{json_kind, only_fields, parse_id, JsonObject};
use super::error::{ApiError, ErrorBody};
use super::AppState;
use crate::data::policy_file::PolicyFile;
use crate::rl::tabular::{ActMode, TabularPolicy};
use crate::store::{self, policies::PolicyRow};

/// Largest batch of states in one action query.
pub const MAX_ACT_BATCH: usize = 65_536;

/// Loaded policies by id.
#[derive(Debug, Default)]
pub struct PolicyCache {
    loaded: RwLock<HashMap<String, Arc<TabularPolicy>>>,
}

impl PolicyCache {
    /// The policy, from memory or its file.
    async fn get(&self, state: &AppState, id: &str) -> Result<(Arc<TabularPolicy>, Option<PolicyRow>), ApiError> {
        if let Some(p) = self.loaded.read().unwrap().get(id) {
            return Ok((p.clone(), None));
        }
        let row = policy_or_404(state, id).await?;
        let bytes = tokio::fs::read(state.store.path_of(&row.path))
            .await
            .map_err(|e| ApiError::Internal(e.into()))?;
        let file: PolicyFile = serde_json::from_slice(&bytes).map_err(|e| ApiError::Internal(e.into()))?;
        let policy = Arc::new(
            file.policy()
                .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("policy file {} has a bad shape", row.path)))?,
        );
        self.loaded.write().unwrap().insert(id.to_string(), policy.clone());
        Ok((policy, Some(row)))
    }
}

/// A trained policy.
#[derive(Debug, Serialize, ToSchema)]
pub struct PolicyView {
    pub id: String,
    pub job_id: String,
    pub dataset_id: String,
    /// `tabular`.
    pub kind: String,
    pub algorithm: String,
    pub states: i64,
    pub actions: i64,
    /// SHA-256 of the policy file.
    pub sha256: String,
    pub created_at: String,
    /// Where to download the file.
    pub download: String,
}

/// An action query (documentation schema; validated by hand).
#[derive(Debug, Serialize, ToSchema)]
pub struct ActRequest {
    /// State ids, each in [0, S).
    pub states: Vec<u64>,
    /// sample (default) | greedy | distribution.
    pub mode: Option<String>,
    /// Seed of the sampler (sample mode); random if absent, and returned either way.
    pub seed: Option<u64>,
}

/// Answers, one per queried state.
#[derive(Debug, Serialize, ToSchema)]
pub struct ActResponse {
    pub actions: Vec<usize>,
    /// `log pi(a|s)` of each returned action.
    pub log_probs: Vec<f64>,
    /// `pi(.|s)` per state (distribution mode only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub probabilities: Option<Vec<Vec<f64>>>,
    /// The sampler's seed (sample mode only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

async fn policy_or_404(state: &AppState, id: &str) -> Result<PolicyRow, ApiError> {
    store::policies::get(&state.store.pool, id)
        .await?
        .ok_or_else(|| ApiError::NotFound {
            resource: "policy",
            id: id.to_string(),
            field: Some("id".into()),
        })
}

/// A policy's metadata.
#[utoipa::path(get, path = "/v1/policies/{id}", tag = "policies",
    params(("id" = String, Path, description = "Policy id (uuid)")),
    responses((status = 200, body = PolicyView), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn get_policy(State(state): State<AppState>, Path(id): Path<String>) -> Result<Json<PolicyView>, ApiError> {
    let id = parse_id("id", &id)?;
    let row = policy_or_404(&state, &id).await?;
    Ok(Json(PolicyView {
        download: format!("/v1/policies/{}/download", row.id),
        id: row.id,
        job_id: row.job_id,
        dataset_id: row.dataset_id,
        kind: row.kind,
        algorithm: row.algorithm,
        states: row.states,
        actions: row.actions,
        sha256: row.sha256,
        created_at: row.created_at,
    }))
}

/// The policy file: a self-describing JSON document (format `bopah.tabular-policy`).
#[utoipa::path(get, path = "/v1/policies/{id}/download", tag = "policies",
    params(("id" = String, Path, description = "Policy id (uuid)")),
    responses((status = 200, body = PolicyFile), (status = 404, body = ErrorBody)))]
pub async fn download_policy(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<impl IntoResponse, ApiError> {
    let id = parse_id("id", &id)?;
    let row = policy_or_404(&state, &id).await?;
    let bytes = tokio::fs::read(state.store.path_of(&row.path))
        .await
        .map_err(|e| ApiError::Internal(e.into()))?;
    Ok((
        [
            (header::CONTENT_TYPE, "application/json".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"policy-{id}.json\""),
            ),
        ],
        bytes,
    ))
}

/// Query actions for a batch of states.
#[utoipa::path(post, path = "/v1/policies/{id}/act", tag = "policies",
    params(("id" = String, Path, description = "Policy id (uuid)")),
    request_body = ActRequest,
    responses(
        (status = 200, body = ActResponse),
        (status = 400, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 415, body = ErrorBody),
        (status = 422, description = "A state out of range (named by index) or a bad mode", body = ErrorBody),
    ))]
pub async fn act(
    State(state): State<AppState>,
    Path(id): Path<String>,
    JsonObject(body): JsonObject,
) -> Result<Json<ActResponse>, ApiError> {
    let id = parse_id("id", &id)?;
    only_fields(&body, &["states", "mode", "seed"])?;
    let mode = match body.get("mode") {
        None | Some(Value::Null) => ActMode::Sample,
        Some(Value::String(m)) => match m.as_str() {
            "sample" => ActMode::Sample,
            "greedy" => ActMode::Greedy,
            "distribution" => ActMode::Distribution,
            other => {
                return Err(ApiError::invalid_request(
                    "mode",
                    format!("expected sample, greedy or distribution, got '{other}'"),
                ))
            }
        },
        Some(v) => {
            return Err(ApiError::invalid_request(
                "mode",
                format!("expected a string, got {}", json_kind(v)),
            ))
        }
    };
    let seed =
        match body.get("seed") {
            None | Some(Value::Null) => None,
            Some(v) => Some(v.as_u64().ok_or_else(|| {
                ApiError::invalid_request("seed", format!("expected a non-negative integer, got {v}"))
            })?),
        };
    let states = match body.get("states") {
        Some(Value::Array(a)) if !a.is_empty() && a.len() <= MAX_ACT_BATCH => a,
        Some(Value::Array(a)) => {
            return Err(ApiError::invalid_request(
                "states",
                format!("expected 1 to {MAX_ACT_BATCH} states, got {}", a.len()),
            ))
        }
        None => return Err(ApiError::invalid_request("states", "missing")),
        Some(v) => {
            return Err(ApiError::invalid_request(
                "states",
                format!("expected an array, got {}", json_kind(v)),
            ))
        }
    };
    let (policy, _) = state.policies.get(&state, &id).await?;
    let mut ids = Vec::with_capacity(states.len());
    for (i, v) in states.iter().enumerate() {
        match v.as_u64() {
            Some(s) if (s as usize) < policy.states => ids.push(s as usize),
            Some(s) => {
                return Err(ApiError::Unprocessable {
                    code: "state_out_of_range",
                    field: Some(format!("states[{i}]")),
                    row: None,
                    message: format!("state {s} at index {i} is out of range (states = {})", policy.states),
                })
            }
            None => {
                return Err(ApiError::invalid_request(
                    &format!("states[{i}]"),
                    format!("expected a non-negative integer state id, got {v}"),
                ))
            }
        }
    }
    let seed = (mode == ActMode::Sample).then(|| seed.unwrap_or_else(rand::random));
    let mut rng = ChaCha8Rng::seed_from_u64(seed.unwrap_or(0));
    let (mut actions, mut log_probs) = (Vec::with_capacity(ids.len()), Vec::with_capacity(ids.len()));
    for &s in &ids {
        let a = policy.act(s, mode, &mut rng);
        actions.push(a.action);
        log_probs.push(a.log_prob);
    }
    let probabilities = (mode == ActMode::Distribution).then(|| ids.iter().map(|&s| policy.row(s).to_vec()).collect());
    Ok(Json(ActResponse {
        actions,
        log_probs,
        probabilities,
        seed,
    }))
}
