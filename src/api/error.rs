//! The one error type of the HTTP API. Every variant has a stable snake_case `code` and a
//! status; the body is `{"error": {"code", "message", "field"?, "row"?}}`. A 5xx body never
//! carries the cause: the cause is logged with the request's span.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use crate::config::Quota;
use crate::data::dataset::{DatasetError, DatasetErrorKind};
use crate::data::limits::Limit;
use crate::data::params::{ParamError, ParamErrorKind};
use crate::store::StoreError;
use crate::vocabulary::ErrorCode;

/// The error body.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

/// What went wrong.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code, e.g. `invalid_dataset`, `not_found`.
    pub code: ErrorCode,
    pub message: String,
    /// The offending query parameter, body field or dataset column.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// 1-based row of an upload (JSONL line or CSV record).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub row: Option<usize>,
}

/// Every way a request can fail.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400 `invalid_query` / `invalid_id`: a query or path parameter is missing or malformed.
    #[error("{message}")]
    BadParameter {
        code: ErrorCode,
        field: String,
        message: String,
    },
    /// 400 `malformed_body`: the body is not JSON / JSON lines / CSV at all.
    #[error("{message}")]
    MalformedBody {
        field: Option<String>,
        row: Option<usize>,
        message: String,
    },
    /// 401 `missing_api_key` / `invalid_api_key` / `revoked_api_key`: `--auth keys` and no
    /// usable `Authorization: Bearer` key.
    #[error("{message}")]
    Unauthenticated { code: ErrorCode, message: String },
    /// 403 `forbidden`: the key's role may not do this.
    #[error("{message}")]
    Forbidden { message: String },
    /// 404 `not_found`.
    #[error("{resource} {id} not found")]
    NotFound {
        resource: &'static str,
        id: String,
        field: Option<String>,
    },
    /// 409: the resource is in a state that does not allow this (`dataset_in_use`,
    /// `job_finished`, `no_result`).
    #[error("{message}")]
    Conflict { code: ErrorCode, message: String },
    /// 413 `quota_bytes_exceeded` or 429 `quota_datasets_exceeded`,
    /// `quota_active_jobs_exceeded`, `quota_steps_exceeded`: the tenant is at a quota.
    #[error("{message}")]
    OverQuota { quota: Quota, message: String },
    /// 429 `rate_limited`: the caller's key is past `--act-rate` or `--upload-rate`.
    #[error("{message}")]
    RateLimited { message: String },
    /// 413 `payload_too_large`.
    #[error("the body exceeds the limit of {limit} bytes")]
    PayloadTooLarge { limit: u64 },
    /// 415 `unsupported_media_type`.
    #[error("{message}")]
    UnsupportedMediaType { message: String },
    /// 422: well-formed but invalid (`invalid_dataset`, `empty_dataset`, `unsupported_kind`,
    /// `invalid_request`, `unknown_algorithm`, `unsupported_algorithm`, `invalid_params`,
    /// `state_out_of_range`, and past a configured limit `max_states_exceeded`,
    /// `max_actions_exceeded`, `max_state_action_pairs_exceeded`, `max_observation_dim_exceeded`,
    /// `max_action_dim_exceeded`).
    #[error("{message}")]
    Unprocessable {
        code: ErrorCode,
        field: Option<String>,
        row: Option<usize>,
        message: String,
    },
    /// 404 `unknown_route`: no route has this path.
    #[error("no route {method} {path}; the routes are listed in /openapi.json")]
    UnknownRoute { method: String, path: String },
    /// 405 `method_not_allowed`: the route does not take this method (`Allow` lists those it does).
    #[error("{path} does not take {method}")]
    MethodNotAllowed { method: String, path: String },
    /// 414 `uri_too_long`.
    #[error("the request target is {length} bytes; the limit is {limit}")]
    UriTooLong { length: usize, limit: usize },
    /// 431 `headers_too_large`.
    #[error("the request has {count} headers of {bytes} bytes in all; the limits are {max_headers} headers and {max_bytes} bytes", max_headers = super::refusals::MAX_HEADERS, max_bytes = super::refusals::MAX_HEADER_BYTES)]
    HeadersTooLarge { count: usize, bytes: usize },
    /// 503 `shutting_down`.
    #[error("the server is shutting down")]
    ShuttingDown,
    /// 500 `internal`: logged, never shown.
    #[error("internal error: {0}")]
    Internal(#[from] anyhow::Error),
}

impl ApiError {
    pub fn bad_query(field: &str, message: impl Into<String>) -> Self {
        ApiError::BadParameter {
            code: ErrorCode::InvalidQuery,
            field: field.into(),
            message: message.into(),
        }
    }

    pub fn invalid_request(field: &str, message: impl Into<String>) -> Self {
        ApiError::Unprocessable {
            code: ErrorCode::InvalidRequest,
            field: Some(field.into()),
            row: None,
            message: message.into(),
        }
    }

    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::BadParameter { .. } | ApiError::MalformedBody { .. } => StatusCode::BAD_REQUEST,
            ApiError::Unauthenticated { .. } => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden { .. } => StatusCode::FORBIDDEN,
            ApiError::NotFound { .. } | ApiError::UnknownRoute { .. } => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed { .. } => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::UriTooLong { .. } => StatusCode::URI_TOO_LONG,
            ApiError::HeadersTooLarge { .. } => StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            ApiError::Conflict { .. } => StatusCode::CONFLICT,
            ApiError::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::OverQuota {
                quota: Quota::Bytes, ..
            } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::OverQuota { .. } | ApiError::RateLimited { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::UnsupportedMediaType { .. } => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::Unprocessable { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::ShuttingDown => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn detail(&self) -> ErrorDetail {
        let (code, field, row) = match self {
            ApiError::BadParameter { code, field, .. } => (*code, Some(field.clone()), None),
            ApiError::MalformedBody { field, row, .. } => (ErrorCode::MalformedBody, field.clone(), *row),
            ApiError::Unauthenticated { code, .. } => (*code, Some("Authorization".into()), None),
            ApiError::Forbidden { .. } => (ErrorCode::Forbidden, Some("Authorization".into()), None),
            ApiError::NotFound { field, .. } => (ErrorCode::NotFound, field.clone(), None),
            ApiError::UnknownRoute { .. } => (ErrorCode::UnknownRoute, Some("path".into()), None),
            ApiError::MethodNotAllowed { .. } => (ErrorCode::MethodNotAllowed, Some("method".into()), None),
            ApiError::UriTooLong { .. } => (ErrorCode::UriTooLong, Some("uri".into()), None),
            ApiError::HeadersTooLarge { .. } => (ErrorCode::HeadersTooLarge, Some("headers".into()), None),
            ApiError::Conflict { code, .. } => (*code, None, None),
            ApiError::PayloadTooLarge { .. } => (ErrorCode::PayloadTooLarge, Some("body".into()), None),
            ApiError::RateLimited { .. } => (ErrorCode::RateLimited, Some("Authorization".into()), None),
            ApiError::OverQuota { quota, .. } => {
                let (code, field) = match quota {
                    Quota::Bytes => (ErrorCode::QuotaBytesExceeded, "body"),
                    Quota::Datasets => (ErrorCode::QuotaDatasetsExceeded, "body"),
                    Quota::ActiveJobs => (ErrorCode::QuotaActiveJobsExceeded, "dataset_id"),
                    Quota::Steps => (ErrorCode::QuotaStepsExceeded, "params.steps"),
                };
                (code, Some(field.into()), None)
            }
            ApiError::UnsupportedMediaType { .. } => {
                (ErrorCode::UnsupportedMediaType, Some("content-type".into()), None)
            }
            ApiError::Unprocessable { code, field, row, .. } => (*code, field.clone(), *row),
            ApiError::ShuttingDown => (ErrorCode::ShuttingDown, None, None),
            ApiError::Internal(_) => (ErrorCode::Internal, None, None),
        };
        let message = match self {
            ApiError::Internal(_) => "internal error; the cause is in the server log".to_string(),
            other => other.to_string(),
        };
        ErrorDetail {
            code,
            message,
            field,
            row,
        }
    }
}

impl ApiError {
    /// The body of an error made outside [`ApiError`] (the framework's refusals).
    pub fn error_body(code: ErrorCode, message: String) -> ErrorBody {
        ErrorBody {
            error: ErrorDetail {
                code,
                message,
                field: None,
                row: None,
            },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(cause) = &self {
            tracing::error!(error = ?cause, "request failed");
        }
        let mut response = (self.status(), Json(ErrorBody { error: self.detail() })).into_response();
        if matches!(self, ApiError::Unauthenticated { .. }) {
            response.headers_mut().insert(
                axum::http::header::WWW_AUTHENTICATE,
                axum::http::HeaderValue::from_static("Bearer realm=\"bopah\""),
            );
        }
        response
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        ApiError::Internal(anyhow::Error::new(e))
    }
}

/// The code of a request past one of the dataset limits.
pub fn limit_code(limit: Limit) -> ErrorCode {
    match limit {
        Limit::States => ErrorCode::MaxStatesExceeded,
        Limit::Actions => ErrorCode::MaxActionsExceeded,
        Limit::StateActionPairs => ErrorCode::MaxStateActionPairsExceeded,
        Limit::ObservationDim => ErrorCode::MaxObservationDimExceeded,
        Limit::ActionDim => ErrorCode::MaxActionDimExceeded,
    }
}

impl From<DatasetError> for ApiError {
    fn from(e: DatasetError) -> Self {
        let row = (e.row > 0).then_some(e.row);
        let message = e.to_string();
        match e.kind {
            DatasetErrorKind::Malformed => ApiError::MalformedBody {
                field: Some(e.field),
                row,
                message,
            },
            kind => ApiError::Unprocessable {
                code: match kind {
                    DatasetErrorKind::Empty => ErrorCode::EmptyDataset,
                    DatasetErrorKind::LimitExceeded(limit) => limit_code(limit),
                    _ => ErrorCode::InvalidDataset,
                },
                field: Some(e.field),
                row,
                message,
            },
        }
    }
}

impl From<ParamError> for ApiError {
    fn from(e: ParamError) -> Self {
        let field = if e.field == "algorithm" || e.field == "params" {
            e.field.clone()
        } else {
            format!("params.{}", e.field)
        };
        ApiError::Unprocessable {
            code: match e.kind {
                ParamErrorKind::UnsupportedAlgorithm => ErrorCode::UnsupportedAlgorithm,
                ParamErrorKind::UnsupportedKind => ErrorCode::UnsupportedKind,
                ParamErrorKind::InvalidParams => ErrorCode::InvalidParams,
            },
            field: Some(field),
            row: None,
            message: e.to_string(),
        }
    }
}
