//! `/v1/policies`: a trained policy's metadata, its self-describing file, and batched action
//! queries (sample / greedy / distribution, each with `log pi(a|s)`). Policies are immutable,
//! so they are read from their file once and kept in memory.

use std::collections::HashMap;
use std::fmt::Write;
use std::sync::{Arc, RwLock};

use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::IntoResponse;
use axum::Json;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use utoipa::ToSchema;

use super::auth::Caller;
use super::body::{parse_id, JsonBody, JsonBytes, RequestBody};
use super::error::{ApiError, ErrorBody};
use super::query::{PageQuery, QueryParameters, QueryParams};
use super::AppState;
use crate::auth::Role;
use crate::data::continuous_policy_file::ContinuousPolicyFile;
use crate::data::onnx::{continuous_policy_model, tabular_policy_model, ModelInfo};
use crate::data::policy_file::PolicyFile;
use crate::rl::continuous::policy::{ContinuousAction, ContinuousPolicy, PolicyHead};
use crate::rl::tabular::{ActMode, TabularPolicy};
use crate::vocabulary::{Algorithm, DatasetKind, ErrorCode};

use crate::store::{self, policies::PolicyRow};

/// Largest batch of states in one action query.
pub const MAX_ACT_BATCH: usize = 65_536;

/// Loaded policies by id, each with its tenant.
#[derive(Debug, Default)]
pub struct PolicyCache {
    loaded: RwLock<HashMap<String, (String, Arc<LoadedPolicy>)>>,
}

/// A policy in memory. A tabular one has `log pi(a|s)` already rendered as JSON numbers
/// (formatting 256 floats per query was a third of a batch-256 query's handler time).
#[derive(Debug)]
pub enum LoadedPolicy {
    Tabular {
        policy: TabularPolicy,
        log_prob_json: Vec<String>,
    },
    Continuous(ContinuousPolicy),
}

impl PolicyCache {
    /// Forget a deleted policy.
    pub fn evict(&self, id: &str) {
        self.loaded.write().unwrap().remove(id);
    }

    /// The caller's policy, from memory or its file (a 404 for another tenant's).
    async fn get(
        &self,
        state: &AppState,
        caller: &Caller,
        id: &str,
    ) -> Result<(Arc<LoadedPolicy>, Option<PolicyRow>), ApiError> {
        if let Some((tenant, p)) = self.loaded.read().unwrap().get(id) {
            caller.owns(tenant, || policy_not_found(id))?;
            return Ok((p.clone(), None));
        }
        let row = policy_of(state, caller, id).await?;
        let bytes = tokio::fs::read(state.store.path_of(&row.path))
            .await
            .map_err(|e| ApiError::Internal(e.into()))?;
        let bad_shape = || ApiError::Internal(anyhow::anyhow!("policy file {} has a bad shape", row.path));
        let policy = if row.kind == DatasetKind::Continuous {
            let file: ContinuousPolicyFile =
                serde_json::from_slice(&bytes).map_err(|e| ApiError::Internal(e.into()))?;
            LoadedPolicy::Continuous(file.policy().ok_or_else(bad_shape)?)
        } else {
            let file: PolicyFile = serde_json::from_slice(&bytes).map_err(|e| ApiError::Internal(e.into()))?;
            let policy = file.policy().ok_or_else(bad_shape)?;
            let log_prob_json = policy
                .log_probabilities
                .iter()
                .map(|l| serde_json::to_string(l).unwrap_or_else(|_| "null".into()))
                .collect();
            LoadedPolicy::Tabular { policy, log_prob_json }
        };
        let policy = Arc::new(policy);
        self.loaded
            .write()
            .unwrap()
            .insert(id.to_string(), (row.tenant.clone(), policy.clone()));
        Ok((policy, Some(row)))
    }
}

/// A trained policy.
#[derive(Debug, Serialize, ToSchema)]
pub struct PolicyView {
    pub id: String,
    pub job_id: String,
    pub dataset_id: String,
    /// `tabular` or `continuous`.
    pub kind: DatasetKind,
    pub algorithm: Algorithm,
    /// Tabular: S and A (null for continuous policies).
    pub states: Option<i64>,
    pub actions: Option<i64>,
    /// Continuous: the sizes of the observation and action vectors (absent for tabular ones).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub observation_dim: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_dim: Option<i64>,
    /// SHA-256 of the policy file.
    pub sha256: String,
    pub created_at: String,
    /// Where to download the file.
    pub download: String,
    /// Where to download the policy as an ONNX model.
    pub onnx: String,
}

/// How a tabular policy answers: draw from `pi(.|s)`, take its most likely action, or also
/// report the whole row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum TabularActMode {
    #[default]
    Sample,
    Greedy,
    Distribution,
}

/// An action query to a tabular policy.
#[derive(Debug, serde::Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"states": [0, 3, 7], "mode": "greedy"}))]
pub struct ActRequest {
    /// State ids, each in [0, S); 1 to 65,536 of them.
    pub states: Vec<u64>,
    /// sample (default) | greedy | distribution.
    #[serde(default)]
    pub mode: Option<TabularActMode>,
    /// Seed of the sampler (sample mode); random if absent, and returned either way.
    #[serde(default)]
    pub seed: Option<u64>,
}

impl RequestBody for ActRequest {}

/// How a continuous policy answers. For BCQ and BEAR, sample is their own rule (the best of
/// their candidates ranked by their first Q head) and mean the generator's deterministic action
/// (BCQ: the decoded z = 0, perturbed). VAE-decoder policies (VAE-BC, BCQ) have no
/// distribution. best-of-n (KLAC, AC-BOPAH, BCQ, BEAR): the best of the policy's candidates by
/// its own critic (KLAC and AC-BOPAH: 10 draws from pi ranked by the mean of the reward
/// critic's Q heads, as the authors' code acts); BC and VAE-BC have no critic to rank by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ContinuousActMode {
    #[default]
    Sample,
    Mean,
    Distribution,
    BestOfN,
}

/// An action query to a continuous policy.
#[derive(Debug, serde::Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"observations": [[1.0, 0.0, 0.5]], "mode": "mean"}))]
pub struct ContinuousActRequest {
    /// Raw observations, each of the policy's `observation_dim` finite numbers; 1 to 65,536.
    pub observations: Vec<Vec<f64>>,
    /// sample (default) | mean | distribution | best-of-n.
    #[serde(default)]
    pub mode: Option<ContinuousActMode>,
    /// Seed of the sampler (sample and best-of-n modes); random if absent, and returned either way.
    #[serde(default)]
    pub seed: Option<u64>,
}

impl RequestBody for ContinuousActRequest {}

/// Either kind of act query.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum AnyActRequest {
    Tabular(ActRequest),
    Continuous(ContinuousActRequest),
}

/// Answers of a continuous policy, one per observation.
#[derive(Debug, Serialize, ToSchema)]
pub struct ContinuousActResponse {
    /// In environment units: `max_action * tanh(u)`; `u` sampled (sample) or the mean (mean,
    /// distribution); for BCQ and BEAR see the request's `mode`.
    pub actions: Vec<Vec<f32>>,
    /// `log pi(a|s)` of each returned action (tanh-Gaussian density in the policy's (-1, 1)
    /// action units); null for a VAE-decoder policy, which has no density, and for a ranked or
    /// perturbed action (BCQ, BEAR's sample).
    pub log_probs: Vec<Option<f32>>,
    /// Mean and standard deviation of the pre-tanh Gaussian (distribution mode only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean: Option<Vec<Vec<f32>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub std: Option<Vec<Vec<f32>>>,
    /// The sampler's seed (sample mode only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

/// Either kind of act answer.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum AnyActResponse {
    Tabular(ActResponse),
    Continuous(ContinuousActResponse),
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

fn policy_not_found(id: &str) -> ApiError {
    ApiError::NotFound {
        resource: "policy",
        id: id.to_string(),
        field: Some("id".into()),
    }
}

/// The caller's policy `id` (already parsed): a 404 if there is none or it is another tenant's.
async fn policy_of(state: &AppState, caller: &Caller, id: &str) -> Result<PolicyRow, ApiError> {
    let row = store::policies::get(&state.store.pool, id)
        .await?
        .ok_or_else(|| policy_not_found(id))?;
    caller.owns(&row.tenant, || policy_not_found(id))?;
    Ok(row)
}

/// A policy's metadata.
#[utoipa::path(get, path = "/v1/policies/{id}", tag = "policies",
    params(("id" = String, Path, description = "Policy id (uuid)")),
    responses((status = 200, body = PolicyView), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn get_policy(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<PolicyView>, ApiError> {
    let id = parse_id("id", &id)?;
    Ok(Json(PolicyView::of(policy_of(&state, &caller, &id).await?)))
}

impl PolicyView {
    fn of(row: PolicyRow) -> PolicyView {
        let tabular = row.kind == DatasetKind::Tabular;
        PolicyView {
            download: download_url(&row.id),
            onnx: format!("{}?format=onnx", download_url(&row.id)),
            id: row.id,
            job_id: row.job_id,
            dataset_id: row.dataset_id,
            kind: row.kind,
            algorithm: row.algorithm,
            states: tabular.then_some(row.states),
            actions: tabular.then_some(row.actions),
            observation_dim: row.observation_dim,
            action_dim: row.action_dim,
            sha256: row.sha256,
            created_at: row.created_at,
        }
    }
}

/// A page of policies.
#[derive(Debug, Serialize, ToSchema)]
pub struct PolicyList {
    pub policies: Vec<PolicyView>,
    /// Policies in all.
    pub total: i64,
    pub limit: i64,
    pub offset: i64,
}

/// List policies, newest first, paged like jobs and datasets.
#[utoipa::path(get, path = "/v1/policies", tag = "policies",
    params(PageQuery),
    responses((status = 200, body = PolicyList), (status = 400, body = ErrorBody)))]
pub async fn list_policies(
    State(state): State<AppState>,
    caller: Caller,
    QueryParams(page): QueryParams<PageQuery>,
) -> Result<Json<PolicyList>, ApiError> {
    let (limit, offset) = page.resolve();
    let rows = store::policies::list(&state.store.pool, &caller.tenant, limit, offset).await?;
    Ok(Json(PolicyList {
        policies: rows.into_iter().map(PolicyView::of).collect(),
        total: store::policies::count(&state.store.pool, Some(&caller.tenant)).await?,
        limit,
        offset,
    }))
}

/// Delete a policy and its file. Its job and the job's result stay; the result then names a
/// policy that answers 404.
#[utoipa::path(delete, path = "/v1/policies/{id}", tag = "policies",
    params(("id" = String, Path, description = "Policy id (uuid)")),
    responses((status = 204, description = "Deleted"), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn delete_policy(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    caller.require(Role::Member, "deleting a policy")?;
    let id = parse_id("id", &id)?;
    policy_of(&state, &caller, &id).await?;
    match store::policies::delete(&state.store.pool, &id).await? {
        Some(path) => {
            state.policies.evict(&id);
            let _ = tokio::fs::remove_file(state.store.path_of(&path)).await;
            Ok(StatusCode::NO_CONTENT)
        }
        None => Err(policy_not_found(&id)),
    }
}

/// Where a policy's file is downloaded from.
pub fn download_url(policy_id: &str) -> String {
    format!("/v1/policies/{policy_id}/download")
}

/// Either kind of policy file.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
#[allow(clippy::large_enum_variant)] // a documentation schema, never built
pub enum AnyPolicyFile {
    Tabular(PolicyFile),
    Continuous(ContinuousPolicyFile),
}

/// What `download` serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum PolicyFormat {
    /// The self-describing policy file.
    #[default]
    Json,
    /// An ONNX model (opset 17) of the policy (see `data::onnx`).
    Onnx,
}

/// A policy download's query parameters.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct PolicyDownloadQuery {
    /// `json` (default) or `onnx`.
    pub format: Option<PolicyFormat>,
}

impl QueryParameters for PolicyDownloadQuery {}

/// The policy file: a self-describing JSON document (`format`: `bopah.tabular-policy`, or
/// `bopah.continuous-policy` with the networks, the observation standardiser and, for AC-BOPAH,
/// the learned alpha). With `?format=onnx`, an ONNX model (opset 17): a tanh-Gaussian actor
/// (AC-BOPAH, KLAC, BC, BEAR) takes `observation` and standard normal `noise` and gives
/// `action = max_action tanh(mean + exp(log_std) noise)`, `mean` and `log_std` (zero noise: the
/// mean action); a VAE decoder (VAE-BC, BCQ, with BCQ's perturbation) takes the latent as
/// `noise` and gives `action`; a tabular policy takes `state` and gives `probabilities` and the
/// greedy `action`.
#[utoipa::path(get, path = "/v1/policies/{id}/download", tag = "policies",
    params(("id" = String, Path, description = "Policy id (uuid)"), PolicyDownloadQuery),
    responses(
        (status = 200, description = "The policy file (format=json), or its ONNX model (format=onnx)",
            content((AnyPolicyFile = "application/json"), (inline(super::body::BinaryFile) = "application/onnx"))),
        (status = 400, body = ErrorBody),
        (status = 404, body = ErrorBody),
    ))]
pub async fn download_policy(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    QueryParams(query): QueryParams<PolicyDownloadQuery>,
) -> Result<impl IntoResponse, ApiError> {
    let id = parse_id("id", &id)?;
    let row = policy_of(&state, &caller, &id).await?;
    let (bytes, content_type, extension) = match query.format.unwrap_or_default() {
        PolicyFormat::Json => {
            let bytes = tokio::fs::read(state.store.path_of(&row.path))
                .await
                .map_err(|e| ApiError::Internal(e.into()))?;
            (bytes, "application/json", "json")
        }
        PolicyFormat::Onnx => {
            let (policy, _) = state.policies.get(&state, &caller, &id).await?;
            let info = ModelInfo {
                policy_id: id.clone(),
                algorithm: row.algorithm.to_string(),
            };
            let bytes = match policy.as_ref() {
                LoadedPolicy::Tabular { policy, .. } => tabular_policy_model(policy, &info),
                LoadedPolicy::Continuous(policy) => continuous_policy_model(policy, &info),
            };
            (bytes, "application/onnx", "onnx")
        }
    };
    Ok((
        [
            (header::CONTENT_TYPE, content_type.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"policy-{id}.{extension}\""),
            ),
        ],
        bytes,
    ))
}

/// Query actions for a batch of states.
#[utoipa::path(post, path = "/v1/policies/{id}/act", tag = "policies",
    params(("id" = String, Path, description = "Policy id (uuid)")),
    request_body = AnyActRequest,
    responses(
        (status = 200, body = AnyActResponse),
        (status = 400, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 415, body = ErrorBody),
        (status = 422, description = "A state out of range or an observation of the wrong length (named by index)", body = ErrorBody),
    ))]
pub async fn act(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    JsonBytes(bytes): JsonBytes,
) -> Result<impl IntoResponse, ApiError> {
    let id = parse_id("id", &id)?;
    let (loaded, _) = state.policies.get(&state, &caller, &id).await?;
    let (policy, log_prob_json) = match &*loaded {
        LoadedPolicy::Tabular { policy, log_prob_json } => (policy, log_prob_json),
        LoadedPolicy::Continuous(policy) => {
            let body = act_continuous(policy, &bytes)?;
            return Ok(([(header::CONTENT_TYPE, "application/json")], body));
        }
    };
    let query = JsonBody::<ActRequest>::parse(&bytes)?;
    let mode = match query.mode.unwrap_or_default() {
        TabularActMode::Sample => ActMode::Sample,
        TabularActMode::Greedy => ActMode::Greedy,
        TabularActMode::Distribution => ActMode::Distribution,
    };
    if query.states.is_empty() || query.states.len() > MAX_ACT_BATCH {
        return Err(ApiError::invalid_request(
            "states",
            format!("expected 1 to {MAX_ACT_BATCH} states, got {}", query.states.len()),
        ));
    }
    let (seed, states) = (query.seed, query.states);
    if let Some(i) = states.iter().position(|s| *s as usize >= policy.states) {
        return Err(ApiError::Unprocessable {
            code: ErrorCode::StateOutOfRange,
            field: Some(format!("states[{i}]")),
            row: None,
            message: format!(
                "state {} at index {i} is out of range (states = {})",
                states[i], policy.states
            ),
        });
    }
    let ids: Vec<usize> = states.iter().map(|s| *s as usize).collect();
    let seed = (mode == ActMode::Sample).then(|| seed.unwrap_or_else(rand::random));
    let mut rng = ChaCha8Rng::seed_from_u64(seed.unwrap_or(0));
    let answers: Vec<(usize, usize)> = ids.iter().map(|&s| (s, policy.act(s, mode, &mut rng).action)).collect();
    // The ActResponse document, written directly.
    let mut out = String::with_capacity(32 + answers.len() * 24);
    out.push_str("{\"actions\":[");
    let mut digits = itoa::Buffer::new();
    for (i, (_, a)) in answers.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push_str(digits.format(*a));
    }
    out.push_str("],\"log_probs\":[");
    for (i, (s, a)) in answers.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push_str(&log_prob_json[s * policy.actions + a]);
    }
    out.push(']');
    if mode == ActMode::Distribution {
        let rows: Vec<&[f64]> = ids.iter().map(|&s| policy.row(s)).collect();
        out.push_str(",\"probabilities\":");
        out.push_str(&serde_json::to_string(&rows).map_err(|e| ApiError::Internal(e.into()))?);
    }
    if let Some(seed) = seed {
        let _ = write!(out, ",\"seed\":{seed}");
    }
    out.push('}');
    Ok(([(header::CONTENT_TYPE, "application/json")], out))
}

/// Answer a continuous act body.
fn act_continuous(policy: &ContinuousPolicy, bytes: &[u8]) -> Result<String, ApiError> {
    let query = JsonBody::<ContinuousActRequest>::parse(bytes)?;
    // (draws randomly, reports the Gaussian, ranks candidates)
    let (sample, distribution, best_of_n) = match query.mode.unwrap_or_default() {
        ContinuousActMode::Sample => (true, false, false),
        ContinuousActMode::Mean => (false, false, false),
        ContinuousActMode::Distribution => (false, true, false),
        ContinuousActMode::BestOfN => (true, false, true),
    };
    if best_of_n && policy.ranking.is_none() {
        return Err(ApiError::invalid_request(
            "mode",
            "this policy (BC or VAE-BC) has no critic to rank candidates by: use sample or mean",
        ));
    }
    let (seed, rows) = (query.seed, query.observations);
    if rows.is_empty() || rows.len() > MAX_ACT_BATCH {
        return Err(ApiError::invalid_request(
            "observations",
            format!("expected 1 to {MAX_ACT_BATCH} observations, got {}", rows.len()),
        ));
    }
    let od = policy.observation_dim();
    let mut observations = Vec::with_capacity(rows.len());
    for (i, row) in rows.iter().enumerate() {
        let field = format!("observations[{i}]");
        let values = row;
        if values.len() != od {
            return Err(ApiError::Unprocessable {
                code: ErrorCode::ObservationShape,
                field: Some(field),
                row: None,
                message: format!(
                    "expected {od} numbers (the policy's observation_dim), got {}",
                    values.len()
                ),
            });
        }
        let mut obs = Vec::with_capacity(od);
        for (j, v) in values.iter().enumerate() {
            match *v as f32 {
                x if x.is_finite() => obs.push(x),
                _ => {
                    return Err(ApiError::invalid_request(
                        &format!("observations[{i}][{j}]"),
                        format!("expected a finite number within f32 range, got {v}"),
                    ))
                }
            }
        }
        observations.push(obs);
    }
    if distribution && policy.head != PolicyHead::TanhGaussian {
        return Err(ApiError::invalid_request(
            "mode",
            "a VAE-decoder policy (VAE-BC, BCQ) has no Gaussian to report: use sample or mean",
        ));
    }
    let seed = sample.then(|| seed.unwrap_or_else(rand::random));
    let mut rng = ChaCha8Rng::seed_from_u64(seed.unwrap_or(0));
    let answers: Vec<_> = observations
        .iter()
        .map(|o| match best_of_n {
            true => ContinuousAction {
                action: policy.best_of_n(o, &mut rng).expect("checked: the policy ranks"),
                log_prob: None,
                mean: None,
                std: None,
            },
            false => policy.act(o, sample, &mut rng),
        })
        .collect();
    let response = ContinuousActResponse {
        log_probs: answers.iter().map(|a| a.log_prob).collect(),
        mean: distribution.then(|| answers.iter().map(|a| a.mean.clone().unwrap_or_default()).collect()),
        std: distribution.then(|| answers.iter().map(|a| a.std.clone().unwrap_or_default()).collect()),
        actions: answers.into_iter().map(|a| a.action).collect(),
        seed,
    };
    serde_json::to_string(&response).map_err(|e| ApiError::Internal(e.into()))
}
