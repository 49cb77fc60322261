//! Refusals that happen outside the handlers, in the API's own error shape: an unknown route
//! (404 `unknown_route`), a method the route does not take (405 `method_not_allowed`, with
//! `Allow`), a request head past the limits below (414 `uri_too_long`, 431
//! `headers_too_large`), and any other plain-text refusal of the framework (an extractor's
//! rejection), whose status is kept and whose text becomes the message. So every 4xx and 5xx
//! carries `{"error": {"code", "message"}}`.
//!
//! hyper reads a request head into a buffer of about 400 KiB, takes at most 100 headers and a
//! URI of at most 64 KiB; a head past those never reaches this layer and hyper answers it with
//! a bare status. The limits here sit well inside them, so a client sees the error body for
//! any head hyper can read.

use axum::body::Body;
use axum::extract::Request;
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use http_body_util::BodyExt;

use super::error::ApiError;
use crate::vocabulary::ErrorCode;

/// Longest accepted request target (path and query), in bytes.
pub const MAX_URI_BYTES: usize = 8 * 1024;
/// Most request headers.
pub const MAX_HEADERS: usize = 64;
/// Largest total size of the request headers (names and values), in bytes.
pub const MAX_HEADER_BYTES: usize = 32 * 1024;

/// The router's fallback: no route has this path.
pub async fn unknown_route(method: Method, uri: Uri) -> ApiError {
    ApiError::UnknownRoute {
        method: method.to_string(),
        path: uri.path().chars().take(200).collect(),
    }
}

/// The router's fallback for a known path with a method it does not serve.
pub async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::MethodNotAllowed {
        method: method.to_string(),
        path: uri.path().chars().take(200).collect(),
    }
}

/// The code of a refusal the framework made with this status.
fn code_of(status: StatusCode) -> ErrorCode {
    match status {
        StatusCode::NOT_FOUND => ErrorCode::NotFound,
        StatusCode::METHOD_NOT_ALLOWED => ErrorCode::MethodNotAllowed,
        StatusCode::PAYLOAD_TOO_LARGE => ErrorCode::PayloadTooLarge,
        StatusCode::URI_TOO_LONG => ErrorCode::UriTooLong,
        StatusCode::UNSUPPORTED_MEDIA_TYPE => ErrorCode::UnsupportedMediaType,
        StatusCode::UNPROCESSABLE_ENTITY => ErrorCode::InvalidRequest,
        StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE => ErrorCode::HeadersTooLarge,
        s if s.is_server_error() => ErrorCode::Internal,
        // 400 and any other refusal the framework makes (none is known besides those above).
        _ => ErrorCode::BadRequest,
    }
}

/// Refuse a head past the limits; give any error response without a JSON body one.
pub async fn in_error_shape(req: Request, next: Next) -> Response {
    let target = req.uri().path_and_query().map_or(0, |p| p.as_str().len());
    if target > MAX_URI_BYTES {
        return ApiError::UriTooLong {
            length: target,
            limit: MAX_URI_BYTES,
        }
        .into_response();
    }
    let headers = req.headers();
    let bytes: usize = headers.iter().map(|(n, v)| n.as_str().len() + v.len()).sum();
    if headers.len() > MAX_HEADERS || bytes > MAX_HEADER_BYTES {
        return ApiError::HeadersTooLarge {
            count: headers.len(),
            bytes,
        }
        .into_response();
    }
    let response = next.run(req).await;
    let status = response.status();
    let json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || json {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    // The framework's refusals are short plain text; read at most a little of it.
    let text = match http_body_util::Limited::new(body, 4096).collect().await {
        Ok(b) => String::from_utf8_lossy(&b.to_bytes()).trim().to_string(),
        Err(_) => String::new(),
    };
    let message = if text.is_empty() || status.is_server_error() {
        status.canonical_reason().unwrap_or("refused").to_string()
    } else {
        text
    };
    let body = ApiError::error_body(code_of(status), message);
    let bytes = serde_json::to_vec(&body).unwrap_or_default();
    parts.headers.remove(header::CONTENT_LENGTH);
    parts
        .headers
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Response::from_parts(parts, Body::from(bytes))
}

#[cfg(test)]
mod tests {
    use axum::routing::get;
    use axum::Router;
    use tower::ServiceExt;

    use super::*;

    #[tokio::test]
    async fn a_plain_text_refusal_gets_the_error_body_and_keeps_its_status_and_headers() {
        let app = Router::new()
            .route(
                "/plain",
                get(|| async {
                    (
                        StatusCode::BAD_REQUEST,
                        [("x-kept", "1")],
                        "Failed to deserialize query string",
                    )
                }),
            )
            .route("/ok", get(|| async { "fine" }))
            .layer(axum::middleware::from_fn(in_error_shape));
        let res = app
            .clone()
            .oneshot(Request::get("/plain").body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::BAD_REQUEST);
        assert_eq!(res.headers()["x-kept"], "1");
        assert_eq!(res.headers()[header::CONTENT_TYPE], "application/json");
        let body = res.into_body().collect().await.unwrap().to_bytes();
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(v["error"]["code"], "bad_request");
        assert_eq!(v["error"]["message"], "Failed to deserialize query string");
        let res = app
            .oneshot(Request::get("/ok").body(Body::empty()).unwrap())
            .await
            .unwrap();
        let body = res.into_body().collect().await.unwrap().to_bytes();
        assert_eq!(&body[..], b"fine", "a success passes untouched");
    }
}
