//! Errors as RFC 9457 problem details, for a client that asks for them: a request whose
//! `Accept` names `application/problem+json` gets every 4xx and 5xx as
//! `{"type": "about:blank", "title", "status", "detail", "instance", "code", "field"?, "row"?}`
//! with that content type (`code`, `field` and `row` are the extension members, the same as the
//! default body's). Without it the default `{"error": {...}}` body stays as it is. One
//! middleware, outside [`super::refusals::in_error_shape`], so it sees every error body.

use axum::body::Body;
use axum::extract::Request;
use axum::http::{header, HeaderValue};
use axum::middleware::Next;
use axum::response::Response;
use http_body_util::BodyExt;
use serde_json::{json, Map, Value};

pub const PROBLEM_JSON: &str = "application/problem+json";

/// Whether an `Accept` header asks for problem details.
fn wants_problem(req: &Request) -> bool {
    req.headers()
        .get_all(header::ACCEPT)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|item| {
            let mut parts = item.split(';');
            let media = parts.next().unwrap_or("").trim();
            // `q=0` refuses the type.
            let refused =
                parts.any(|p| matches!(p.trim().strip_prefix("q="), Some(q) if q.trim().parse::<f32>() == Ok(0.0)));
            media.eq_ignore_ascii_case(PROBLEM_JSON) && !refused
        })
}

/// The problem document for an error body of this status at this path.
pub fn problem_of(status: u16, error: &Map<String, Value>, instance: &str) -> Value {
    let title = axum::http::StatusCode::from_u16(status)
        .ok()
        .and_then(|s| s.canonical_reason())
        .unwrap_or("Error");
    let mut problem = json!({
        "type": "about:blank",
        "title": title,
        "status": status,
        "detail": error.get("message").cloned().unwrap_or(Value::Null),
        "instance": instance,
        "code": error.get("code").cloned().unwrap_or(Value::Null),
    });
    for key in ["field", "row"] {
        if let Some(v) = error.get(key) {
            problem[key] = v.clone();
        }
    }
    problem
}

pub async fn negotiate(req: Request, next: Next) -> Response {
    if !wants_problem(&req) {
        return next.run(req).await;
    }
    let instance = req.uri().path().to_string();
    let response = next.run(req).await;
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let bytes = match http_body_util::Limited::new(body, 64 * 1024).collect().await {
        Ok(b) => b.to_bytes(),
        Err(_) => return Response::from_parts(parts, Body::empty()),
    };
    let parsed: Option<Map<String, Value>> = serde_json::from_slice::<Value>(&bytes)
        .ok()
        .and_then(|v| v.get("error").and_then(|e| e.as_object()).cloned());
    let Some(error) = parsed else {
        return Response::from_parts(parts, Body::from(bytes));
    };
    let problem = problem_of(status.as_u16(), &error, &instance);
    parts.headers.remove(header::CONTENT_LENGTH);
    parts
        .headers
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    Response::from_parts(parts, Body::from(serde_json::to_vec(&problem).unwrap_or_default()))
}
