//! Request counters and latency histograms per route, kept by a middleware and rendered with the
//! job counts as Prometheus text by `GET /metrics`. The operator tenant's admins see the whole
//! server; another tenant's admins see their own tenant's job and dataset counts, and no request
//! counters (those are the server's, every tenant's traffic together).

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;

use super::AppState;

/// Upper bounds of the latency buckets, in seconds.
pub const LATENCY_BUCKETS: [f64; 14] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0, 30.0,
];

#[derive(Debug, Default, Clone)]
struct Histogram {
    buckets: [u64; LATENCY_BUCKETS.len()],
    count: u64,
    sum: f64,
}

/// Whose counts a `/metrics` answer holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MetricsScope<'a> {
    /// Every tenant's, and the request metrics (an admin of the operator tenant).
    Server,
    /// This tenant's jobs and datasets only.
    Tenant(&'a str),
}

/// Counters by (method, route, status) and latency by (method, route).
#[derive(Debug, Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    latency: Mutex<BTreeMap<(String, String), Histogram>>,
}

impl Metrics {
    pub fn record(&self, method: &str, route: &str, status: u16, seconds: f64) {
        *self
            .requests
            .lock()
            .unwrap()
            .entry((method.to_string(), route.to_string(), status))
            .or_default() += 1;
        let mut lat = self.latency.lock().unwrap();
        let h = lat.entry((method.to_string(), route.to_string())).or_default();
        h.count += 1;
        h.sum += seconds;
        if let Some(i) = LATENCY_BUCKETS.iter().position(|b| seconds <= *b) {
            h.buckets[i] += 1;
        }
    }

    /// Prometheus text exposition of the given gauges, plus the request metrics when `scope` is
    /// the whole server.
    pub fn render(
        &self,
        jobs_by_status: &[(crate::vocabulary::JobStatus, i64)],
        datasets: i64,
        scope: MetricsScope<'_>,
    ) -> String {
        let mut out = String::new();
        if let MetricsScope::Tenant(tenant) = scope {
            let _ = writeln!(
                out,
                "# The counts of tenant {tenant:?} only; the server's request metrics are the operator tenant's to read."
            );
        }
        out.push_str("# HELP bopah_jobs Jobs by status.\n# TYPE bopah_jobs gauge\n");
        for (s, n) in jobs_by_status {
            let _ = writeln!(out, "bopah_jobs{{status=\"{s}\"}} {n}");
        }
        out.push_str("# HELP bopah_datasets Stored datasets.\n# TYPE bopah_datasets gauge\n");
        let _ = writeln!(out, "bopah_datasets {datasets}");
        if let MetricsScope::Tenant(_) = scope {
            return out;
        }
        out.push_str("# HELP bopah_http_requests_total HTTP requests by route and status.\n");
        out.push_str("# TYPE bopah_http_requests_total counter\n");
        for ((m, r, s), n) in self.requests.lock().unwrap().iter() {
            let _ = writeln!(
                out,
                "bopah_http_requests_total{{method=\"{m}\",route=\"{r}\",status=\"{s}\"}} {n}"
            );
        }
        out.push_str("# HELP bopah_http_request_duration_seconds Request latency.\n");
        out.push_str("# TYPE bopah_http_request_duration_seconds histogram\n");
        for ((m, r), h) in self.latency.lock().unwrap().iter() {
            let mut cumulative = 0;
            for (b, c) in LATENCY_BUCKETS.iter().zip(h.buckets) {
                cumulative += c;
                let _ = writeln!(
                    out,
                    "bopah_http_request_duration_seconds_bucket{{method=\"{m}\",route=\"{r}\",le=\"{b}\"}} {cumulative}"
                );
            }
            let _ = writeln!(
                out,
                "bopah_http_request_duration_seconds_bucket{{method=\"{m}\",route=\"{r}\",le=\"+Inf\"}} {}",
                h.count
            );
            let _ = writeln!(
                out,
                "bopah_http_request_duration_seconds_sum{{method=\"{m}\",route=\"{r}\"}} {}",
                h.sum
            );
            let _ = writeln!(
                out,
                "bopah_http_request_duration_seconds_count{{method=\"{m}\",route=\"{r}\"}} {}",
                h.count
            );
        }
        out
    }
}

/// The middleware: time every request under its route template (not its concrete path).
pub async fn track(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = req.method().to_string();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let response = next.run(req).await;
    state.metrics.record(
        &method,
        &route,
        response.status().as_u16(),
        start.elapsed().as_secs_f64(),
    );
    response
}
