//! `/v1/datasets`: upload (streamed to a temporary file, hashed, size-limited, then validated
//! row by row; nothing is stored unless every row passes), list, show with summary statistics,
//! delete.

use std::path::PathBuf;

use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use futures_util::StreamExt;
use serde::Serialize;
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;
use utoipa::ToSchema;

use super::auth::Caller;
use super::body::{media_type, parse_id};
use super::error::{ApiError, ErrorBody};
use super::idempotency;
use super::query::{PageQuery, QueryParameters, QueryParams};
use super::AppState;
use crate::auth::Role;
use crate::config::Quota;
use crate::data::dataset::Dimensions;
use crate::data::summary::{ContinuousSummary, DatasetSummary};
use crate::data::upload::{parse_upload, UploadFormat, UploadedDataset};
use crate::store::datasets::{DatasetRow, DeleteOutcome, Stored};
use crate::store::idempotency::Answer;
use crate::store::{self, files};
use crate::vocabulary::{DatasetKind, ErrorCode};

/// A stored dataset.
#[derive(Debug, Serialize, ToSchema)]
pub struct DatasetView {
    pub id: String,
    pub name: String,
    /// `tabular` (integer states and actions) or `continuous` (vectors).
    pub kind: DatasetKind,
    /// `jsonl`, `csv` or `npz`: the uploaded file's format.
    pub format: String,
    pub episodes: i64,
    pub transitions: i64,
    /// Tabular: S and A (null for continuous datasets).
    pub states: Option<i64>,
    pub actions: Option<i64>,
    /// Continuous: the sizes of the state and action vectors (absent for tabular datasets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub observation_dim: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_dim: Option<i64>,
    /// Size of the uploaded file.
    pub bytes: i64,
    pub created_at: String,
    /// SHA-256 (hex) of the uploaded file.
    pub sha256: String,
    /// Only in `GET /v1/datasets/{id}`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<SummaryView>,
}

/// Summary statistics of either kind of dataset.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum SummaryView {
    Tabular(DatasetSummary),
    Continuous(ContinuousSummary),
}

impl DatasetView {
    fn of(row: DatasetRow, with_summary: bool) -> Result<DatasetView, ApiError> {
        let internal = |e: serde_json::Error| ApiError::Internal(e.into());
        let summary = match (with_summary, row.kind) {
            (false, _) => None,
            (true, DatasetKind::Continuous) => Some(SummaryView::Continuous(
                serde_json::from_str(&row.summary).map_err(internal)?,
            )),
            (true, DatasetKind::Tabular) => Some(SummaryView::Tabular(
                serde_json::from_str(&row.summary).map_err(internal)?,
            )),
        };
        let tabular = row.kind == DatasetKind::Tabular;
        Ok(DatasetView {
            id: row.id,
            name: row.name,
            kind: row.kind,
            format: row.format,
            episodes: row.episodes,
            transitions: row.transitions,
            states: tabular.then_some(row.states),
            actions: tabular.then_some(row.actions),
            observation_dim: row.observation_dim,
            action_dim: row.action_dim,
            bytes: row.bytes,
            created_at: row.created_at,
            sha256: row.sha256,
            summary,
        })
    }
}

/// The dataset list.
#[derive(Debug, Serialize, ToSchema)]
pub struct DatasetList {
    pub datasets: Vec<DatasetView>,
    /// Datasets in all.
    pub total: i64,
    pub limit: i64,
    pub offset: i64,
}

/// An upload's query parameters.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct UploadQuery {
    /// A name for the dataset, 1 to 200 characters.
    pub name: String,
    /// jsonl, csv or npz; implied by the Content-Type when absent.
    pub format: Option<UploadFormat>,
    /// Tabular: the number of states S (default: the largest id + 1).
    #[param(value_type = Option<u32>, minimum = 1)]
    pub states: Option<Count>,
    /// Tabular: the number of actions A (default: the largest id + 1).
    #[param(value_type = Option<u32>, minimum = 1)]
    pub actions: Option<Count>,
}

impl QueryParameters for UploadQuery {}

/// A declared count: 1 to 2^32 - 1 (what it may then allocate is bounded by the limits).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(try_from = "u64")]
pub struct Count(pub usize);

impl TryFrom<u64> for Count {
    type Error = String;
    fn try_from(n: u64) -> Result<Count, String> {
        match u32::try_from(n) {
            Ok(c) if c >= 1 => Ok(Count(c as usize)),
            _ => Err(format!("expected a positive integer below 2^32, got {n}")),
        }
    }
}

/// The content types an upload of `format` may be sent as; the first is the one a download
/// of it is served as.
fn media_types(format: UploadFormat) -> &'static [&'static str] {
    match format {
        UploadFormat::Csv => &["text/csv", "text/plain", "application/octet-stream"],
        UploadFormat::Npz => &["application/x-npz", "application/zip", "application/octet-stream"],
        UploadFormat::Jsonl => &[
            "application/x-ndjson",
            "application/jsonl",
            "application/jsonlines",
            "application/json",
            "text/plain",
            "application/octet-stream",
        ],
    }
}

/// What an upload's query and content type settle: the format and declared dimensions.
fn upload_format(q: &UploadQuery, headers: &HeaderMap) -> Result<(UploadFormat, Dimensions), ApiError> {
    let name = q.name.trim();
    if name.is_empty() || name.len() > 200 {
        return Err(ApiError::bad_query("name", "required: 1 to 200 characters"));
    }
    let media = media_type(headers);
    let format = match q.format {
        Some(f) => f,
        None => match media.as_deref() {
            Some("text/csv") => UploadFormat::Csv,
            Some("application/x-ndjson" | "application/jsonl" | "application/jsonlines") => UploadFormat::Jsonl,
            Some("application/x-npz" | "application/zip") => UploadFormat::Npz,
            _ => {
                return Err(ApiError::bad_query(
                    "format",
                    "required (jsonl, csv or npz) unless the content type tells",
                ))
            }
        },
    };
    let accepted = media_types(format);
    if let Some(m) = &media {
        if !accepted.contains(&m.as_str()) {
            return Err(ApiError::UnsupportedMediaType {
                message: format!(
                    "a {} upload takes Content-Type {}; got {m}",
                    format.as_str(),
                    accepted.join(", ")
                ),
            });
        }
    }
    Ok((
        format,
        Dimensions {
            states: q.states.map(|c| c.0),
            actions: q.actions.map(|c| c.0),
        },
    ))
}

/// Removes a file when dropped, unless disarmed: no upload is left half-stored.
struct RemoveOnDrop(Option<PathBuf>);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Upload a dataset.
///
/// The body is the file itself: JSON lines, CSV with a header, or a D4RL-style NPZ. Rows:
/// `episode` (int or string), `step` (optional int), `state`, `action`, `reward`,
/// `next_state`, `terminal`, `timeout` (optional), `behaviour_prob` (optional, the logged
/// mu(a|s)). Integer states and actions make a tabular dataset (S and A inferred as max + 1
/// unless given); arrays (CSV: `state_0..` columns) make a continuous one. NPZ keys:
/// observations, actions, rewards, terminals, and optionally next_observations and timeouts
/// (`np.savez` or `np.savez_compressed`; float32 or float64; flags as bool, float or int).
#[utoipa::path(
    post,
    path = "/v1/datasets",
    tag = "datasets",
    params(UploadQuery, ("Idempotency-Key" = Option<String>, Header,
        description = "1 to 255 visible ASCII characters: a retry with the same key and upload gets the first answer and stores nothing new")),
    request_body(description = "The file itself: JSON lines (one row per transition), CSV with a header, or a D4RL-style NPZ",
        content(
            (String = "application/x-ndjson"),
            (String = "text/csv"),
            (inline(super::body::BinaryFile) = "application/x-npz"),
            (inline(super::body::BinaryFile) = "application/octet-stream"),
        )),
    responses(
        (status = 201, description = "Stored", body = DatasetView),
        (status = 400, description = "Bad query or malformed rows", body = ErrorBody),
        (status = 409, description = "The Idempotency-Key was used for another upload", body = ErrorBody),
        (status = 413, description = "Larger than the upload limit", body = ErrorBody),
        (status = 415, description = "Wrong content type", body = ErrorBody),
        (status = 422, description = "A row breaks a rule (named row and field)", body = ErrorBody),
    )
)]
pub async fn upload_dataset(
    State(state): State<AppState>,
    caller: Caller,
    QueryParams(query): QueryParams<UploadQuery>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    caller.require(Role::Member, "uploading a dataset")?;
    let (format, dims) = upload_format(&query, &headers)?;
    // A malformed key is refused before the body is read.
    let requested_key = idempotency::requested(&headers)?;
    let limit = state.max_upload_bytes;
    if let Some(len) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
    {
        if len > limit {
            return Err(ApiError::PayloadTooLarge { limit });
        }
    }
    let id = uuid::Uuid::new_v4().to_string();
    let part = state.store.path_of(&format!("uploads/{id}.part"));
    let mut guard = RemoveOnDrop(Some(part.clone()));
    let mut file = tokio::fs::File::create(&part)
        .await
        .map_err(|e| ApiError::Internal(e.into()))?;
    let mut hasher = Sha256::new();
    let mut bytes: u64 = 0;
    let mut stream = body.into_data_stream();
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| ApiError::MalformedBody {
            field: Some("body".into()),
            row: None,
            message: format!("the upload was cut off: {e}"),
        })?;
        bytes += chunk.len() as u64;
        if bytes > limit {
            return Err(ApiError::PayloadTooLarge { limit });
        }
        hasher.update(&chunk);
        file.write_all(&chunk).await.map_err(|e| ApiError::Internal(e.into()))?;
    }
    file.sync_all().await.map_err(|e| ApiError::Internal(e.into()))?;
    drop(file);
    if bytes == 0 {
        return Err(ApiError::Unprocessable {
            code: ErrorCode::EmptyDataset,
            field: Some("body".into()),
            row: None,
            message: "the body is empty: no rows".into(),
        });
    }
    let sha256 = files::hex(&hasher.finalize());
    let declared = format!("{:?} {:?}", query.states.map(|c| c.0), query.actions.map(|c| c.0));
    let key = idempotency::bind(
        requested_key,
        &caller.tenant,
        ROUTE,
        &[
            query.name.trim().as_bytes(),
            format.as_str().as_bytes(),
            declared.as_bytes(),
            sha256.as_bytes(),
        ],
    );
    if let Some(key) = &key {
        if let Some(answer) = idempotency::replay(&state.store.pool, key).await? {
            return Ok(answer);
        }
    }
    let limits = state.limits;
    let parse_path = part.clone();
    let (dataset, summary) = tokio::task::spawn_blocking(move || {
        let f = std::fs::File::open(&parse_path)?;
        Ok::<_, std::io::Error>(parse_upload(f, format, dims, &limits).map(|d| {
            let s = match &d {
                UploadedDataset::Tabular(t) => serde_json::to_string(&DatasetSummary::of(t)),
                UploadedDataset::Continuous(c) => serde_json::to_string(&ContinuousSummary::of(c)),
            };
            (d, s)
        }))
    })
    .await
    .map_err(|e| ApiError::Internal(e.into()))?
    .map_err(|e| ApiError::Internal(e.into()))??;
    let relative = format!("datasets/{id}.{}", format.as_str());
    let final_path = state.store.path_of(&relative);
    tokio::fs::rename(&part, &final_path)
        .await
        .map_err(|e| ApiError::Internal(e.into()))?;
    guard.0 = Some(final_path);
    let (episodes, transitions, states, actions, dims) = match &dataset {
        UploadedDataset::Tabular(t) => (t.episodes.len(), t.transitions(), t.states, t.actions, None),
        UploadedDataset::Continuous(c) => (
            c.episodes.len(),
            c.transitions(),
            0,
            0,
            Some((c.observation_dim as i64, c.action_dim as i64)),
        ),
    };
    let row = DatasetRow {
        id,
        name: query.name.trim().to_string(),
        kind: dataset.kind(),
        format: format.as_str().into(),
        episodes: episodes as i64,
        transitions: transitions as i64,
        states: states as i64,
        actions: actions as i64,
        bytes: bytes as i64,
        sha256,
        path: relative,
        summary: summary.map_err(|e| ApiError::Internal(e.into()))?,
        created_at: store::now(),
        observation_dim: dims.map(|d| d.0),
        action_dim: dims.map(|d| d.1),
        tenant: caller.tenant.clone(),
    };
    let location = format!("/v1/datasets/{}", row.id);
    let view = DatasetView::of(row.clone(), false)?;
    let answer = match &key {
        None => None,
        Some(_) => Some(Answer {
            status: StatusCode::CREATED.as_u16(),
            response: serde_json::to_string(&view).map_err(|e| ApiError::Internal(e.into()))?,
            location: Some(location.clone()),
        }),
    };
    let keyed = key.as_ref().zip(answer.as_ref());
    match store::datasets::insert(&state.store.pool, &row, &state.quotas, keyed).await? {
        Stored::Inserted => {}
        // Another request with this key won: its dataset stands, this file goes.
        Stored::KeyTaken => return idempotency::after_lost_race(&state.store.pool, key.as_ref().expect("a key")).await,
        Stored::OverQuota(quota, limit) => {
            let message = match quota {
                Quota::Datasets => format!(
                    "tenant {} already has {limit} datasets, its quota; delete one first",
                    caller.tenant
                ),
                _ => format!(
                    "this upload of {bytes} bytes would take tenant {} past its quota of {limit} stored bytes",
                    caller.tenant
                ),
            };
            return Err(ApiError::OverQuota { quota, message });
        }
    }
    guard.0 = None;
    tracing::info!(dataset_id = %row.id, transitions = row.transitions, bytes, "dataset stored");
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(view)).into_response())
}

/// The route an upload's idempotency key belongs to.
const ROUTE: &str = "POST /v1/datasets";

/// List datasets, newest first, paged like jobs.
#[utoipa::path(get, path = "/v1/datasets", tag = "datasets",
    params(PageQuery),
    responses((status = 200, body = DatasetList), (status = 400, body = ErrorBody)))]
pub async fn list_datasets(
    State(state): State<AppState>,
    caller: Caller,
    QueryParams(page): QueryParams<PageQuery>,
) -> Result<Json<DatasetList>, ApiError> {
    let (limit, offset) = page.resolve();
    let rows = store::datasets::list(&state.store.pool, &caller.tenant, limit, offset).await?;
    Ok(Json(DatasetList {
        datasets: rows
            .into_iter()
            .map(|r| DatasetView::of(r, false))
            .collect::<Result<_, _>>()?,
        total: store::datasets::count(&state.store.pool, Some(&caller.tenant)).await?,
        limit,
        offset,
    }))
}

/// A dataset with summary statistics (episode lengths, returns, visit counts).
#[utoipa::path(get, path = "/v1/datasets/{id}", tag = "datasets",
    params(("id" = String, Path, description = "Dataset id (uuid)")),
    responses(
        (status = 200, body = DatasetView),
        (status = 400, description = "Not a uuid", body = ErrorBody),
        (status = 404, body = ErrorBody),
    ))]
pub async fn get_dataset(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<DatasetView>, ApiError> {
    let row = dataset_of(&state, &caller, &id).await?;
    Ok(Json(DatasetView::of(row, true)?))
}

fn dataset_not_found(id: &str) -> ApiError {
    ApiError::NotFound {
        resource: "dataset",
        id: id.to_string(),
        field: Some("id".into()),
    }
}

/// The caller's dataset `id` (path parameter `id`): a 404 if there is none or it is another
/// tenant's.
pub async fn dataset_of(state: &AppState, caller: &Caller, id: &str) -> Result<DatasetRow, ApiError> {
    let id = parse_id("id", id)?;
    let row = store::datasets::get(&state.store.pool, &id)
        .await?
        .ok_or_else(|| dataset_not_found(&id))?;
    caller.owns(&row.tenant, || dataset_not_found(&id))?;
    Ok(row)
}

/// The uploaded file as it came, byte for byte, with its SHA-256 as the `ETag` (a request whose
/// `If-None-Match` names it is answered 304 with no body).
#[utoipa::path(get, path = "/v1/datasets/{id}/download", tag = "datasets",
    params(("id" = String, Path, description = "Dataset id (uuid)")),
    responses(
        (status = 200, description = "The upload as it came (JSON lines, CSV or NPZ)",
            content(("application/x-ndjson"), ("text/csv"), ("application/x-npz"))),
        (status = 304, description = "Not modified: the client's copy has this ETag"),
        (status = 400, description = "Not a uuid", body = ErrorBody),
        (status = 404, body = ErrorBody),
    ))]
pub async fn download_dataset(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<axum::response::Response, ApiError> {
    let row = dataset_of(&state, &caller, &id).await?;
    let id = row.id.clone();
    let etag = format!("\"{}\"", row.sha256);
    let matches = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == etag || t.trim() == "*"));
    if matches {
        return Ok((StatusCode::NOT_MODIFIED, [(header::ETAG, etag)]).into_response());
    }
    let bytes = tokio::fs::read(state.store.path_of(&row.path))
        .await
        .map_err(|e| ApiError::Internal(e.into()))?;
    let media = media_types(row.format.parse().unwrap_or(UploadFormat::Jsonl))[0];
    Ok((
        [
            (header::CONTENT_TYPE, media.to_string()),
            (header::ETAG, etag),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{}.{}\"", id, row.format),
            ),
        ],
        bytes,
    )
        .into_response())
}

/// Delete a dataset and its file (409 while a queued or running job uses it). Finished jobs
/// and their policies are kept.
#[utoipa::path(delete, path = "/v1/datasets/{id}", tag = "datasets",
    params(("id" = String, Path, description = "Dataset id (uuid)")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, body = ErrorBody),
        (status = 409, description = "A queued or running job uses it", body = ErrorBody),
    ))]
pub async fn delete_dataset(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    caller.require(Role::Member, "deleting a dataset")?;
    let id = dataset_of(&state, &caller, &id).await?.id;
    match store::datasets::delete_unless_in_use(&state.store.pool, &id).await? {
        DeleteOutcome::Deleted { path } => {
            let _ = tokio::fs::remove_file(state.store.path_of(&path)).await;
            Ok(StatusCode::NO_CONTENT)
        }
        DeleteOutcome::InUse => Err(ApiError::Conflict {
            code: ErrorCode::DatasetInUse,
            message: format!("dataset {id} is used by a queued or running job; cancel it first"),
        }),
        DeleteOutcome::NotFound => Err(dataset_not_found(&id)),
    }
}
