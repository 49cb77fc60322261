//! `Idempotency-Key` on the creating POSTs (`/v1/datasets`, `/v1/jobs`): a retry with the same
//! key and the same request gets the first answer again (status, body, `Location`, and
//! `Idempotent-Replayed: true`) and creates nothing; the same key with another request is a 409
//! `idempotency_key_reused`. The answer is recorded in the transaction that creates the row
//! (`store::idempotency`), so two racing requests with one key create one resource.

use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

use super::error::ApiError;
use crate::store::files;
use crate::store::idempotency::{self, IdempotencyKey, StoredAnswer};
use crate::vocabulary::ErrorCode;

pub const HEADER: &str = "idempotency-key";
/// Longest key, in bytes.
pub const MAX_KEY_BYTES: usize = 255;

/// The request's `Idempotency-Key` header, checked (`None` without it): read once per request,
/// before the body, and then bound to what the request asks for by [`bind`].
pub fn requested(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let mut values = headers.get_all(HEADER).iter();
    let Some(value) = values.next() else {
        return Ok(None);
    };
    let bad = |message: String| ApiError::BadParameter {
        code: ErrorCode::InvalidHeader,
        field: "Idempotency-Key".into(),
        message,
    };
    if values.next().is_some() {
        return Err(bad("Idempotency-Key is given more than once".into()));
    }
    let key = value.to_str().unwrap_or("");
    if key.is_empty() || key.len() > MAX_KEY_BYTES || !key.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(bad(format!(
            "Idempotency-Key must be 1 to {MAX_KEY_BYTES} visible ASCII characters"
        )));
    }
    Ok(Some(key.to_string()))
}

/// The stored key of a [`requested`] key for `route`: with the hash of what the request asks
/// for (`parts`, each length-prefixed).
pub fn bind(key: Option<String>, tenant: &str, route: &'static str, parts: &[&[u8]]) -> Option<IdempotencyKey> {
    let key = key?;
    let mut hasher = Sha256::new();
    for p in parts {
        hasher.update((p.len() as u64).to_le_bytes());
        hasher.update(p);
    }
    Some(IdempotencyKey {
        tenant: tenant.to_string(),
        route,
        key,
        request_sha256: files::hex(&hasher.finalize()),
    })
}

/// The stored answer under `key`, if there is one: the replay for the same request, a 409 for
/// another.
pub async fn replay(pool: &sqlx::AnyPool, key: &IdempotencyKey) -> Result<Option<Response>, ApiError> {
    let Some(stored) = idempotency::find(pool, key).await? else {
        return Ok(None);
    };
    answer(key, stored).map(Some)
}

fn answer(key: &IdempotencyKey, stored: StoredAnswer) -> Result<Response, ApiError> {
    if stored.request_sha256 != key.request_sha256 {
        return Err(ApiError::Conflict {
            code: ErrorCode::IdempotencyKeyReused,
            message: format!(
                "Idempotency-Key {:?} was used for a different request to {}",
                key.key, key.route
            ),
        });
    }
    let status = u16::try_from(stored.status)
        .ok()
        .and_then(|s| StatusCode::from_u16(s).ok())
        .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("stored status {}", stored.status)))?;
    let mut response = (status, stored.response).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    headers.insert("idempotent-replayed", HeaderValue::from_static("true"));
    if let Some(location) = stored.location.and_then(|l| HeaderValue::from_str(&l).ok()) {
        headers.insert(header::LOCATION, location);
    }
    Ok(response)
}

/// The answer after a lost race for the key (the winner's is stored by now).
pub async fn after_lost_race(pool: &sqlx::AnyPool, key: &IdempotencyKey) -> Result<Response, ApiError> {
    replay(pool, key)
        .await?
        .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("idempotency key {} taken but not found", key.key)))
}
