//! Who is calling (`--auth none|keys`): a middleware that reads `Authorization: Bearer KEY`,
//! checks it against the `api_keys` table ([`crate::auth`] for the format and the HMAC) and
//! puts the [`Caller`] into the request; handlers take it as an extractor and see only their
//! tenant's datasets, jobs and policies (another tenant's is a 404, as one that does not
//! exist). `/healthz` and `/openapi.json` need no key. Under `none` every request is the
//! `default` tenant's admin.

use axum::extract::{FromRequestParts, Request, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::AppState;
use crate::auth::{parse_key, secret_matches, Role};
use crate::store;
use crate::vocabulary::ErrorCode;

pub use crate::auth::Caller;

/// How requests are authenticated.
#[derive(Clone)]
pub enum Authentication {
    /// No keys: everyone is the `default` tenant's admin (only on a loopback address, unless
    /// `--insecure-no-auth`).
    None,
    /// API keys, their HMACs taken under this server secret.
    Keys { server_secret: Vec<u8> },
}

/// Never prints the server secret.
impl std::fmt::Debug for Authentication {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Authentication::None => "Authentication::None",
            Authentication::Keys { .. } => "Authentication::Keys { server_secret: <redacted> }",
        })
    }
}

/// Paths that need no key.
const OPEN: [&str; 2] = ["/healthz", "/openapi.json"];

/// Authenticate the request and attach its [`Caller`] (a 401 answers a missing, malformed,
/// unknown or revoked key).
pub async fn authenticate(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let caller = match &state.authentication {
        Authentication::None => Ok(Caller::unauthenticated_admin()),
        Authentication::Keys { .. } if OPEN.contains(&req.uri().path()) => return next.run(req).await,
        Authentication::Keys { server_secret } => match presented_key(req.headers()) {
            Ok(key) => caller_of(&state, server_secret, &key).await,
            Err(e) => Err(e),
        },
    };
    match caller {
        Ok(caller) => {
            req.extensions_mut().insert(caller);
            next.run(req).await
        }
        Err(e) => e.into_response(),
    }
}

fn unauthenticated(code: ErrorCode, message: &str) -> ApiError {
    ApiError::Unauthenticated {
        code,
        message: message.into(),
    }
}

/// The key of the request's one `Authorization: Bearer` header.
fn presented_key(headers: &HeaderMap) -> Result<String, ApiError> {
    let mut values = headers.get_all(header::AUTHORIZATION).iter();
    let value = values.next().ok_or_else(|| {
        unauthenticated(
            ErrorCode::MissingApiKey,
            "this server needs an API key: send Authorization: Bearer <key>",
        )
    })?;
    if values.next().is_some() {
        return Err(unauthenticated(
            ErrorCode::InvalidApiKey,
            "more than one Authorization header",
        ));
    }
    let key = value
        .to_str()
        .ok()
        .and_then(|v| v.strip_prefix("Bearer "))
        .ok_or_else(|| {
            unauthenticated(
                ErrorCode::InvalidApiKey,
                "the Authorization header must be Bearer <key>",
            )
        })?;
    Ok(key.trim().to_string())
}

/// The caller a presented key names, checked against its stored HMAC.
async fn caller_of(state: &AppState, server_secret: &[u8], key: &str) -> Result<Caller, ApiError> {
    let (id, secret) = parse_key(key).map_err(|why| unauthenticated(ErrorCode::InvalidApiKey, why))?;
    let row = store::api_keys::get(&state.store.pool, id).await?;
    match row {
        Some(row) if secret_matches(server_secret, secret, &row.secret_hmac) => {
            if row.revoked_at.is_some() {
                return Err(unauthenticated(ErrorCode::RevokedApiKey, "this API key was revoked"));
            }
            Ok(Caller {
                tenant: row.tenant,
                role: row.role,
                key_id: Some(row.id),
            })
        }
        _ => Err(unauthenticated(ErrorCode::InvalidApiKey, "unknown API key")),
    }
}

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Caller, ApiError> {
        parts
            .extensions
            .get::<Caller>()
            .cloned()
            .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("no caller: the authentication layer is missing")))
    }
}

impl Caller {
    /// A 403 unless the caller's role is at least `needed`; `what` names the operation.
    pub fn require(&self, needed: Role, what: &str) -> Result<(), ApiError> {
        if self.may(needed) {
            Ok(())
        } else {
            Err(ApiError::Forbidden {
                message: format!(
                    "{what} needs the {} role; this key is a {}",
                    needed.as_str(),
                    self.role.as_str()
                ),
            })
        }
    }

    /// A 404 (as for a resource that does not exist) unless `tenant` is the caller's.
    pub fn owns(&self, tenant: &str, not_found: impl FnOnce() -> ApiError) -> Result<(), ApiError> {
        if tenant == self.tenant {
            Ok(())
        } else {
            Err(not_found())
        }
    }
}
