//! Request parts every handler needs, with failures in the API's own error shape: a JSON body
//! (content type checked, size limited, must be an object), and uuid path ids.

use crate::vocabulary::ErrorCode;
use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::header::CONTENT_TYPE;
use axum::http::HeaderMap;
use serde_json::{Map, Value};

use super::error::ApiError;
pub use crate::data::json_kind;

/// Largest JSON request body (act queries, job submissions).
pub const MAX_JSON_BYTES: usize = 8 << 20;

/// A JSON object body.
#[derive(Debug)]
pub struct JsonObject(pub Map<String, Value>);

/// The raw bytes of a non-empty body sent as `application/json` (for handlers that parse it
/// into a typed struct first and fall back to [`JsonObject::parse`] for a precise error).
#[derive(Debug)]
pub struct JsonBytes(pub Bytes);

/// The media type of a request, lower-cased, without parameters.
pub fn media_type(headers: &HeaderMap) -> Option<String> {
    let v = headers.get(CONTENT_TYPE)?.to_str().ok()?;
    Some(v.split(';').next().unwrap_or("").trim().to_ascii_lowercase())
}

impl<S: Send + Sync> FromRequest<S> for JsonObject {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let JsonBytes(bytes) = JsonBytes::from_request(req, state).await?;
        JsonObject::parse(&bytes)
    }
}

impl JsonObject {
    /// Parse bytes that must hold one JSON object.
    pub fn parse(bytes: &[u8]) -> Result<JsonObject, ApiError> {
        let value: Value = serde_json::from_slice(bytes).map_err(|e| ApiError::MalformedBody {
            field: Some("body".into()),
            row: None,
            message: format!("malformed JSON: {e}"),
        })?;
        match value {
            Value::Object(m) => Ok(JsonObject(m)),
            other => Err(ApiError::invalid_request(
                "body",
                format!("expected a JSON object, got {}", json_kind(&other)),
            )),
        }
    }
}

impl<S: Send + Sync> FromRequest<S> for JsonBytes {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        match media_type(req.headers()).as_deref() {
            Some("application/json") => {}
            Some(t) if t.ends_with("+json") => {}
            other => {
                return Err(ApiError::UnsupportedMediaType {
                    message: format!(
                        "expected Content-Type: application/json, got {}",
                        other.unwrap_or("none")
                    ),
                })
            }
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|e| {
            if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::PayloadTooLarge {
                    limit: MAX_JSON_BYTES as u64,
                }
            } else {
                ApiError::MalformedBody {
                    field: Some("body".into()),
                    row: None,
                    message: format!("cannot read the body: {e}"),
                }
            }
        })?;
        if bytes.iter().all(u8::is_ascii_whitespace) {
            return Err(ApiError::MalformedBody {
                field: Some("body".into()),
                row: None,
                message: "the body is empty; expected a JSON object".into(),
            });
        }
        Ok(JsonBytes(bytes))
    }
}

/// Refuse fields the endpoint does not know.
pub fn only_fields(body: &Map<String, Value>, known: &[&str]) -> Result<(), ApiError> {
    match body.keys().find(|k| !known.contains(&k.as_str())) {
        Some(k) => Err(ApiError::invalid_request(
            k,
            format!("unknown field '{k}' (expected {})", known.join(", ")),
        )),
        None => Ok(()),
    }
}

/// How ids are written: the form the API gives them out in, and the only one it takes, so
/// that one resource has one spelling (in URLs, logs, caches and filters).
pub const UUID_FORM: &str = "(ids are lowercase hyphenated uuids, e.g. 67e55044-10b1-426f-9247-bb680e5fe0c8)";

/// `text` if it is a uuid written as the API writes ids (lowercase, hyphenated, no braces).
pub fn canonical_uuid(text: &str) -> Option<String> {
    let u = uuid::Uuid::try_parse(text).ok()?;
    let canonical = u.hyphenated().to_string();
    (canonical == text).then_some(canonical)
}

/// A uuid from a path segment or query parameter; 400 `invalid_id` otherwise.
pub fn parse_id(field: &str, text: &str) -> Result<String, ApiError> {
    canonical_uuid(text).ok_or_else(|| ApiError::BadParameter {
        code: ErrorCode::InvalidId,
        field: field.into(),
        message: format!("'{text}' is not a uuid {UUID_FORM}"),
    })
}
