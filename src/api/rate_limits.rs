//! Per-key rate limits on `act` and on uploads (`--act-rate`, `--upload-rate`), through
//! tower-governor's layer: a token bucket per caller (its key's id; under `--auth none`, its
//! tenant), refilled at the configured rate and as deep as one second's (`act`) or one
//! minute's (uploads) worth. Past it: 429 `rate_limited` with `Retry-After`.

use axum::http::{HeaderValue, Request};
use axum::response::{IntoResponse, Response};
use tower_governor::governor::GovernorConfigBuilder;
use tower_governor::key_extractor::KeyExtractor;
use tower_governor::{GovernorError, GovernorLayer};

use super::auth::Caller;
use super::error::ApiError;

/// The caller's key id, or its tenant without keys (the authentication layer runs first).
#[derive(Debug, Clone, Copy)]
pub struct CallerKey;

impl KeyExtractor for CallerKey {
    type Key = String;

    fn extract<T>(&self, req: &Request<T>) -> Result<String, GovernorError> {
        let caller = req
            .extensions()
            .get::<Caller>()
            .ok_or(GovernorError::UnableToExtractKey)?;
        Ok(match &caller.key_id {
            Some(id) => format!("key:{id}"),
            None => format!("tenant:{}", caller.tenant),
        })
    }
}

/// A layer of [`per_caller`].
pub type PerCaller =
    GovernorLayer<CallerKey, governor::middleware::NoOpMiddleware<governor::clock::QuantaInstant>, axum::body::Body>;

/// The limits of one server: each `None` where there is none.
#[derive(Clone, Default)]
pub struct RateLayers {
    pub uploads: Option<PerCaller>,
    pub act: Option<PerCaller>,
}

impl std::fmt::Debug for RateLayers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RateLayers")
            .field("uploads", &self.uploads.is_some())
            .field("act", &self.act.is_some())
            .finish()
    }
}

impl RateLayers {
    /// `act` requests per second and uploads per minute per caller (`None`: no limit).
    pub fn new(act_per_second: Option<u32>, uploads_per_minute: Option<u32>) -> RateLayers {
        RateLayers {
            uploads: per_caller(uploads_per_minute, 60, true),
            act: per_caller(act_per_second, 1, false),
        }
    }
}

/// A layer that lets each caller through `per_period` times per `period_seconds` (that many
/// at once, then evenly), or `None` for no limit; `posts_only`: other methods pass freely.
pub fn per_caller(per_period: Option<u32>, period_seconds: u64, posts_only: bool) -> Option<PerCaller> {
    let n = per_period.filter(|&n| n > 0)?;
    let nanos = (period_seconds * 1_000_000_000 / u64::from(n)).max(1);
    let mut builder = GovernorConfigBuilder::default();
    builder.per_nanosecond(nanos).burst_size(n);
    if posts_only {
        builder.methods(vec![axum::http::Method::POST]);
    }
    let config = builder.key_extractor(CallerKey).finish()?;
    Some(GovernorLayer::new(config).error_handler(refusal))
}

fn refusal(e: GovernorError) -> Response {
    match e {
        GovernorError::TooManyRequests { wait_time, .. } => {
            let mut response = ApiError::RateLimited {
                message: format!("too many requests from this key; retry in {wait_time} s"),
            }
            .into_response();
            if let Ok(v) = HeaderValue::from_str(&wait_time.max(1).to_string()) {
                response.headers_mut().insert(axum::http::header::RETRY_AFTER, v);
            }
            response
        }
        other => ApiError::Internal(anyhow::anyhow!("rate limiter: {other}")).into_response(),
    }
}
