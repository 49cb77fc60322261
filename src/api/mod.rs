//! The HTTP API (axum). One module per resource; [`error::ApiError`] is the one error type.
//! Routes are registered through utoipa-axum's `OpenApiRouter`, so a route cannot exist without
//! its entry in the OpenAPI document ([`openapi`], served at `/openapi.json` and committed as
//! `openapi/openapi.json`).

pub mod auth;
pub mod body;
pub mod datasets;
pub mod error;
pub mod idempotency;
pub mod jobs;
pub mod metrics;
pub mod policies;
pub mod problem;
pub mod query;
pub mod quota;
pub mod rate_limits;
pub mod refusals;
pub mod system;

use std::sync::{Arc, OnceLock};

use axum::extract::DefaultBodyLimit;
use axum::http::Request;
use axum::Router;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::data::limits::DatasetLimits;
use crate::jobs::JobQueue;
use crate::store::Store;

/// What every handler can reach; one pointer, cloned per request.
#[derive(Debug, Clone)]
pub struct AppState(Arc<Shared>);

/// The state behind [`AppState`].
#[derive(Debug)]
pub struct Shared {
    pub store: Store,
    pub queue: Arc<JobQueue>,
    pub policies: policies::PolicyCache,
    pub metrics: metrics::Metrics,
    /// Largest accepted dataset upload, in bytes.
    pub max_upload_bytes: u64,
    /// The largest dataset (states, actions, vector lengths) uploads and jobs may have.
    pub limits: DatasetLimits,
    /// Browser origins allowed to call the API (`*`: any); empty, no CORS headers at all.
    pub cors_origins: Vec<String>,
    /// `--auth none|keys`.
    pub authentication: auth::Authentication,
    /// What each tenant may hold.
    pub quotas: crate::config::TenantQuotas,
    /// The per-key limits on uploads and `act`, built once so that every router made from
    /// this state shares their buckets.
    pub rate_layers: rate_limits::RateLayers,
    /// The tenant whose admins read the whole server's `/metrics`.
    pub operator_tenant: String,
}

impl AppState {
    /// The state of a server with these settings.
    pub fn new(
        store: Store,
        queue: Arc<JobQueue>,
        config: &crate::config::ServeConfig,
        authentication: auth::Authentication,
    ) -> AppState {
        AppState(Arc::new(Shared {
            store,
            queue,
            policies: policies::PolicyCache::default(),
            metrics: metrics::Metrics::default(),
            max_upload_bytes: config.max_upload_bytes,
            limits: config.limits(),
            cors_origins: config.cors_origins.clone(),
            authentication,
            quotas: config.quotas(),
            rate_layers: rate_limits::RateLayers::new(config.act_rate, config.upload_rate),
            operator_tenant: config.operator_tenant.clone(),
        }))
    }
}

impl std::ops::Deref for AppState {
    type Target = Shared;
    fn deref(&self) -> &Shared {
        &self.0
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "bopah",
        description = "Offline RL with BOPAH: upload logged transitions, train KL-regularised policies whose alpha(s) is tuned on a validation split, query actions.",
        license(name = "MIT")
    ),
    // Enums that only query parameters use: listed so that their references resolve.
    components(schemas(crate::data::upload::UploadFormat, policies::PolicyFormat)),
    // `--auth keys` needs a bearer key on every route but /healthz and /openapi.json;
    // `--auth none` needs none (the empty requirement).
    modifiers(&BearerKeys),
    security((), ("api_key" = [])),
    tags(
        (name = "datasets", description = "Uploaded batch datasets"),
        (name = "jobs", description = "Training jobs on the queue"),
        (name = "policies", description = "Trained policies and action queries"),
        (name = "system", description = "Health, metrics, this document"),
        (name = "tenant", description = "The caller's tenant: its quotas and what it holds"),
    )
)]
struct ApiDoc;

/// The `api_key` security scheme: `Authorization: Bearer bopah_<id>_<secret>`.
struct BearerKeys;

impl utoipa::Modify for BearerKeys {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "api_key",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .bearer_format("bopah_<16 hex>_<64 hex>")
                    .description(Some("A key from `bopah keys create`, under `serve --auth keys`"))
                    .build(),
            ),
        );
    }
}

fn routes(rates: &rate_limits::RateLayers) -> OpenApiRouter<AppState> {
    use tower::util::option_layer;
    // Uploads and act behind their per-key limits (the layer sees the caller: it runs inside
    // the authentication layer).
    let uploads = OpenApiRouter::new()
        .routes(routes!(datasets::upload_dataset, datasets::list_datasets))
        .layer(option_layer(rates.uploads.clone()));
    let act = OpenApiRouter::new()
        .routes(routes!(policies::act))
        .layer(option_layer(rates.act.clone()));
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(uploads)
        .merge(act)
        .routes(routes!(datasets::get_dataset, datasets::delete_dataset))
        .routes(routes!(datasets::download_dataset))
        .routes(routes!(jobs::submit_job, jobs::list_jobs))
        .routes(routes!(jobs::get_job, jobs::delete_job))
        .routes(routes!(jobs::job_events))
        .routes(routes!(jobs::cancel_job))
        .routes(routes!(jobs::get_result))
        .routes(routes!(policies::list_policies))
        .routes(routes!(policies::get_policy, policies::delete_policy))
        .routes(routes!(policies::download_policy))
        .routes(routes!(quota::get_quota))
        .routes(routes!(system::healthz))
        .routes(routes!(system::metrics))
        .routes(routes!(system::openapi_json))
}

/// The OpenAPI document of [`router`].
pub fn openapi() -> utoipa::openapi::OpenApi {
    routes(&rate_limits::RateLayers::default()).split_for_parts().1
}

/// [`openapi`] as pretty JSON, as committed in `openapi/openapi.json`.
pub fn openapi_text() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| openapi().to_pretty_json().expect("the spec serialises") + "\n")
}

/// The whole application: routes, per-route metrics, request ids and a trace span per request.
pub fn router(state: AppState) -> Router {
    let (router, _) = routes(&state.rate_layers).split_for_parts();
    let router = router
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), auth::authenticate))
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), metrics::track))
        .fallback(refusals::unknown_route)
        .method_not_allowed_fallback(refusals::method_not_allowed)
        .layer(DefaultBodyLimit::max(body::MAX_JSON_BYTES))
        .layer(axum::middleware::from_fn(refusals::in_error_shape))
        .layer(axum::middleware::from_fn(problem::negotiate))
        .layer(TraceLayer::new_for_http().make_span_with(|req: &Request<_>| {
            let id = req
                .headers()
                .get("x-request-id")
                .and_then(|v| v.to_str().ok())
                .unwrap_or("-");
            tracing::info_span!("request", method = %req.method(), uri = %req.uri(), request_id = %id)
        }))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid));
    let router = match cors(&state.cors_origins) {
        Some(layer) => router.layer(layer),
        None => router,
    };
    router.with_state(state)
}

/// The CORS layer for these origins (none when the list is empty): the API's methods, JSON and
/// upload content types, and the headers a client reads back (`Location`, `ETag`, the request id).
fn cors(origins: &[String]) -> Option<tower_http::cors::CorsLayer> {
    use axum::http::{header, HeaderValue, Method};
    use tower_http::cors::{AllowOrigin, CorsLayer};
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([header::CONTENT_TYPE, header::IF_NONE_MATCH, header::AUTHORIZATION])
            .expose_headers([
                header::LOCATION,
                header::ETAG,
                header::HeaderName::from_static("x-request-id"),
            ]),
    )
}
