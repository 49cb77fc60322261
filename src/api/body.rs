//! Request parts every handler needs, with failures in the API's own error shape: a typed JSON
//! body (content type checked, size limited, parsed once into the handler's request type with
//! unknown fields refused), and uuid path ids.
//!
//! A body is parsed straight into its type. Only when that fails is it read again, through
//! `serde_path_to_error`, to name the field at fault: the path of the value that failed
//! (`states[3]`, `params`), or the name of a missing, unknown or repeated field. serde reports
//! those only in its messages (`missing field `x``, `unknown field `x`, expected ...`,
//! `duplicate field `x``), whose form serde itself defines in `serde::de::Error`; [`locate`]
//! reads them back into a field and a [`Failure`].

use crate::vocabulary::ErrorCode;
use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::header::CONTENT_TYPE;
use axum::http::HeaderMap;
use serde::de::DeserializeOwned;
use serde_json::Value;

use super::error::ApiError;
pub use crate::data::json_kind;

/// Largest JSON request body (act queries, job submissions).
pub const MAX_JSON_BYTES: usize = 8 << 20;

/// A request body type: deserialised from JSON with unknown fields denied, and told which error
/// code a failure at a field gets (by default `invalid_request`).
pub trait RequestBody: DeserializeOwned {
    fn code_of(_field: &str, _failure: &Failure) -> ErrorCode {
        ErrorCode::InvalidRequest
    }
}

/// Why a body did not deserialise, read back from serde's error.
#[derive(Debug, Clone, PartialEq)]
pub enum Failure {
    /// A required field is absent.
    Missing,
    /// A field the type does not have.
    Unknown,
    /// A string that is none of an enum's spellings.
    UnknownVariant,
    /// Anything else (a wrong type, a value out of range, a custom refusal).
    Invalid,
}

/// The field at fault and what went wrong there, from a `serde_path_to_error` error.
pub(super) fn locate<E: std::fmt::Display>(error: &serde_path_to_error::Error<E>) -> (String, Failure, String) {
    let message = error.inner().to_string();
    let path = error.path().to_string();
    let join = |name: &str| {
        if path == "." {
            name.to_string()
        } else {
            format!("{path}.{name}")
        }
    };
    let quoted = |rest: &str| {
        rest.strip_prefix('`')
            .and_then(|r| r.split('`').next())
            .map(str::to_string)
    };
    if let Some(name) = message.strip_prefix("missing field ").and_then(quoted) {
        return (join(&name), Failure::Missing, "missing".into());
    }
    if let Some(name) = message.strip_prefix("duplicate field ").and_then(quoted) {
        return (join(&name), Failure::Invalid, "given more than once".into());
    }
    let field = if path == "." { "body".to_string() } else { path };
    if let Some(rest) = message.strip_prefix("unknown field ") {
        let name = quoted(rest).unwrap_or_default();
        let expected = rest
            .split_once(", expected ")
            .map_or("none", |(_, e)| e)
            .replace('`', "");
        return (
            field,
            Failure::Unknown,
            format!("unknown field '{name}' (expected {expected})"),
        );
    }
    let kind = if message.starts_with("unknown variant ") {
        Failure::UnknownVariant
    } else {
        Failure::Invalid
    };
    (field, kind, message.replace('`', "'"))
}

/// A JSON body parsed into `T`.
#[derive(Debug)]
pub struct JsonBody<T>(pub T);

impl<T: RequestBody> JsonBody<T> {
    /// Parse bytes into `T`; on failure, a 400 for bytes that are not JSON, else a 422 naming
    /// the field at fault with `T`'s code for it.
    pub fn parse(bytes: &[u8]) -> Result<T, ApiError> {
        if let Ok(typed) = serde_json::from_slice::<T>(bytes) {
            return Ok(typed);
        }
        let value: Value = serde_json::from_slice(bytes).map_err(|e| ApiError::MalformedBody {
            field: Some("body".into()),
            row: None,
            message: format!("malformed JSON: {e}"),
        })?;
        if !value.is_object() {
            return Err(ApiError::invalid_request(
                "body",
                format!("expected a JSON object, got {}", json_kind(&value)),
            ));
        }
        let error = match serde_path_to_error::deserialize::<_, T>(&value) {
            Ok(typed) => return Ok(typed),
            Err(e) => e,
        };
        let (field, failure, message) = locate(&error);
        Err(ApiError::Unprocessable {
            code: T::code_of(&field, &failure),
            field: Some(field),
            row: None,
            message,
        })
    }
}

impl<S: Send + Sync, T: RequestBody> FromRequest<S> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let JsonBytes(bytes) = JsonBytes::from_request(req, state).await?;
        JsonBody::parse(&bytes).map(JsonBody)
    }
}

/// The raw bytes of a non-empty body sent as `application/json` (for a handler whose body type
/// depends on the resource it addresses).
#[derive(Debug)]
pub struct JsonBytes(pub Bytes);

/// The media type of a request, lower-cased, without parameters.
pub fn media_type(headers: &HeaderMap) -> Option<String> {
    let v = headers.get(CONTENT_TYPE)?.to_str().ok()?;
    Some(v.split(';').next().unwrap_or("").trim().to_ascii_lowercase())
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

/// How ids are written: the form the API gives them out in, and the only one it takes, so
/// that one resource has one spelling (in URLs, logs, caches and filters).
pub const UUID_FORM: &str = "(ids are lowercase hyphenated uuids, e.g. 67e55044-10b1-426f-9247-bb680e5fe0c8)";

/// `text` if it is a uuid written as the API writes ids (lowercase, hyphenated, no braces).
pub fn canonical_uuid(text: &str) -> Option<String> {
    let u = uuid::Uuid::try_parse(text).ok()?;
    let canonical = u.hyphenated().to_string();
    (canonical == text).then_some(canonical)
}

/// A resource id in a request body, as the API writes ids (see [`UUID_FORM`]).
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
#[serde(try_from = "String")]
pub struct BodyId(pub String);

impl TryFrom<String> for BodyId {
    type Error = String;
    fn try_from(text: String) -> Result<BodyId, String> {
        canonical_uuid(&text)
            .map(BodyId)
            .ok_or_else(|| format!("'{text}' is not a uuid {UUID_FORM}"))
    }
}

/// A seed: a non-negative integer that fits the store's signed 64-bit integers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(try_from = "u64")]
pub struct Seed(pub u64);

impl TryFrom<u64> for Seed {
    type Error = String;
    fn try_from(seed: u64) -> Result<Seed, String> {
        if seed <= i64::MAX as u64 {
            Ok(Seed(seed))
        } else {
            Err(format!("expected a non-negative integer up to 2^63 - 1, got {seed}"))
        }
    }
}

/// A uuid from a path segment or query parameter; 400 `invalid_id` otherwise.
pub fn parse_id(field: &str, text: &str) -> Result<String, ApiError> {
    canonical_uuid(text).ok_or_else(|| ApiError::BadParameter {
        code: ErrorCode::InvalidId,
        field: field.into(),
        message: format!("'{text}' is not a uuid {UUID_FORM}"),
    })
}

/// A body of raw bytes, as OpenAPI writes one (`type: string, format: binary`), for uploads and
/// downloads that are files (NPZ, ONNX) rather than JSON.
pub struct BinaryFile;

impl utoipa::PartialSchema for BinaryFile {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{KnownFormat, ObjectBuilder, SchemaFormat, Type};
        ObjectBuilder::new()
            .schema_type(Type::String)
            .format(Some(SchemaFormat::KnownFormat(KnownFormat::Binary)))
            .into()
    }
}

impl utoipa::ToSchema for BinaryFile {}
