//! Per-key rate limits on `act` and on uploads (`--act-rate`, `--upload-rate`), through
//! tower-governor's layer: a token bucket per caller (its key's id; under `--auth none`, its
//! tenant), refilled at the configured rate and as deep as one second's (`act`) or one
//! minute's (uploads) worth. Past it: 429 `rate_limited` with `Retry-After`. A caller whose
//! bucket has filled up again is forgotten by [`RateLayers::prune`], which the server runs every
//! [`PRUNE_EVERY`], so the buckets held are those of the callers active within a bucket's depth.

use axum::http::{HeaderValue, Request};
use axum::response::{IntoResponse, Response};
use tower_governor::governor::{GovernorConfigBuilder, SharedRateLimiter};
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

/// How often a server forgets the callers whose buckets are full again.
pub const PRUNE_EVERY: std::time::Duration = std::time::Duration::from_secs(60);

type Middleware = governor::middleware::NoOpMiddleware<governor::clock::QuantaInstant>;

/// A layer of [`per_caller`].
pub type PerCaller = GovernorLayer<CallerKey, Middleware, axum::body::Body>;

/// The buckets of one limit, by caller.
type Buckets = SharedRateLimiter<String, Middleware>;

/// The limits of one server: each `None` where there is none.
#[derive(Clone, Default)]
pub struct RateLayers {
    pub uploads: Option<PerCaller>,
    pub act: Option<PerCaller>,
    buckets: Vec<Buckets>,
}

impl std::fmt::Debug for RateLayers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RateLayers")
            .field("uploads", &self.uploads.is_some())
            .field("act", &self.act.is_some())
            .field("callers", &self.callers())
            .finish()
    }
}

impl RateLayers {
    /// `act` requests per second and uploads per minute per caller (`None`: no limit).
    pub fn new(act_per_second: Option<u32>, uploads_per_minute: Option<u32>) -> RateLayers {
        let mut buckets = Vec::new();
        let mut layer = |per_period, period_seconds, posts_only| {
            per_caller(per_period, period_seconds, posts_only).map(|(layer, b)| {
                buckets.push(b);
                layer
            })
        };
        let uploads = layer(uploads_per_minute, 60, true);
        let act = layer(act_per_second, 1, false);
        RateLayers { uploads, act, buckets }
    }

    /// Forget every caller whose bucket is full again (it would be let through as a newcomer
    /// is), so the store holds only recently active callers, however many keys come and go.
    pub fn prune(&self) {
        for b in &self.buckets {
            b.retain_recent();
            b.shrink_to_fit();
        }
    }

    /// Callers with a bucket held, over every limit.
    pub fn callers(&self) -> usize {
        self.buckets.iter().map(|b| b.len()).sum()
    }
}

/// A layer that lets each caller through `per_period` times per `period_seconds` (that many
/// at once, then evenly), with its buckets, or `None` for no limit; `posts_only`: other methods
/// pass freely.
pub fn per_caller(per_period: Option<u32>, period_seconds: u64, posts_only: bool) -> Option<(PerCaller, Buckets)> {
    let n = per_period.filter(|&n| n > 0)?;
    let nanos = (period_seconds * 1_000_000_000 / u64::from(n)).max(1);
    let mut builder = GovernorConfigBuilder::default();
    builder.per_nanosecond(nanos).burst_size(n);
    if posts_only {
        builder.methods(vec![axum::http::Method::POST]);
    }
    let config = builder.key_extractor(CallerKey).finish()?;
    let buckets = config.limiter().clone();
    Some((GovernorLayer::new(config).error_handler(refusal), buckets))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prune_forgets_the_callers_whose_buckets_filled_again_and_keeps_the_others() {
        // act: 1,000 a second (a bucket refills within 1 ms); uploads: 1 a minute.
        let layers = RateLayers::new(Some(1000), Some(1));
        let (uploads, act) = (&layers.buckets[0], &layers.buckets[1]);
        for caller in ["key:a", "key:b", "key:c"] {
            assert!(act.check_key(&caller.to_string()).is_ok());
        }
        assert!(uploads.check_key(&"key:a".to_string()).is_ok());
        assert!(uploads.check_key(&"key:a".to_string()).is_err(), "one upload a minute");
        assert_eq!(layers.callers(), 4);
        std::thread::sleep(std::time::Duration::from_millis(20));
        layers.prune();
        // The act buckets are full again; the upload bucket is a minute from full.
        assert_eq!((uploads.len(), act.len()), (1, 0));
        assert!(
            uploads.check_key(&"key:a".to_string()).is_err(),
            "pruning refills nothing"
        );
    }
}
