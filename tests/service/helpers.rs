//! An in-process server on port 0 with a fresh data directory per test (and, when
//! `BOPAH_TEST_DATABASE_URL` names a PostgreSQL server, a fresh database on it, the directory
//! then being the payload directory), and typed helpers.

use std::time::{Duration, Instant};

use bopah::app::Application;
use bopah::config::ServeConfig;
use bopah::http_client::{Client, Reply};
use hyper::http::Method;
use serde_json::{json, Value};

pub const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/bopah_tabular_seed0_zeta0.9.json"
);

pub fn fixture() -> Value {
    serde_json::from_str(&std::fs::read_to_string(FIXTURE).unwrap()).unwrap()
}

/// The fixture's trajectories (`N10` or `N100`) as upload rows: `[s, a, r, s']` steps, the last
/// step terminal when it enters the absorbing state 49, else a timeout.
pub fn fixture_rows(key: &str) -> Vec<Value> {
    let f = fixture();
    let mut rows = Vec::new();
    for (i, ep) in f[key]["trajectories"].as_array().unwrap().iter().enumerate() {
        let steps = ep.as_array().unwrap();
        for (t, s) in steps.iter().enumerate() {
            let last = t + 1 == steps.len();
            let entered = s[3].as_u64() == Some(49);
            rows.push(json!({
                "episode": i, "step": t, "state": s[0], "action": s[1], "reward": s[2],
                "next_state": s[3], "terminal": last && entered, "timeout": last && !entered,
            }));
        }
    }
    rows
}

/// Upload rows of `episodes` Pendulum-v1 episodes of a SAC trained for `behaviour_steps`.
pub fn pendulum_rows(behaviour_steps: usize, episodes: usize, seed: u64) -> Vec<Value> {
    let episodes = bopah::rl::continuous::behaviour_data::behaviour_episodes(
        bopah::rl::envs::pendulum::PendulumVersion::V1,
        behaviour_steps,
        episodes,
        seed,
    )
    .episodes;
    let mut rows = Vec::new();
    for (e, steps) in episodes.iter().enumerate() {
        for (t, s) in steps.iter().enumerate() {
            rows.push(json!({
                "episode": e, "step": t, "state": s.state, "action": s.action, "reward": s.reward,
                "next_state": s.next_state, "terminal": s.terminal, "timeout": s.timeout,
            }));
        }
    }
    rows
}

/// What an uninterrupted run of BOPAH gives on the fixture's 50-state, 4-action `body` with
/// `params` and `seed`, straight through the library: alpha per state and the validation
/// return (what a job interrupted and resumed must reproduce).
pub fn direct_bopah(body: &str, params: &Value, seed: u64) -> (Vec<f64>, f64) {
    use bopah::data::dataset::{parse_jsonl, Dimensions};
    use bopah::data::limits::DatasetLimits;
    use bopah::data::params::{tabular_job_spec, DatasetShape};
    let dims = Dimensions {
        states: Some(50),
        actions: Some(4),
    };
    let data = parse_jsonl(body.as_bytes(), dims, &DatasetLimits::default()).unwrap();
    let shape = DatasetShape {
        states: 50,
        actions: 4,
        episodes: data.episodes.len(),
    };
    let spec = tabular_job_spec(bopah::vocabulary::Algorithm::Bopah, params, shape).unwrap();
    let run =
        bopah::training::tabular::run_tabular_job(&data, &spec, seed, &mut |_| std::ops::ControlFlow::Continue(()))
            .unwrap();
    (run.alpha.unwrap().1, run.validation_return)
}

/// A job result's alpha values.
pub fn result_alpha(result: &Value) -> Vec<f64> {
    result["alpha"]["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

pub fn jsonl(rows: &[Value]) -> String {
    rows.iter().map(|r| r.to_string() + "\n").collect()
}

/// A running server and its data directory.
pub struct TestApp {
    pub client: Client,
    /// The server's state, for socket-free requests through [`TestApp::router`] (dropped
    /// before a stop: the server's store waits for its last clone).
    state: Option<bopah::api::AppState>,
    pub dir: tempfile::TempDir,
    /// The app's PostgreSQL database (None: the embedded SQLite store in `dir`).
    pub database_url: Option<String>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

/// Whether this run of the suite is on PostgreSQL (`BOPAH_TEST_DATABASE_URL`).
pub fn on_postgres() -> bool {
    crate::postgres::admin_url().is_some()
}

pub async fn spawn_app() -> TestApp {
    spawn_app_with(2, |_| {}).await
}

/// A server with `workers` workers (0: jobs stay queued) and a tweaked config.
pub async fn spawn_app_with(workers: usize, tweak: impl FnOnce(&mut ServeConfig)) -> TestApp {
    let parts = TestAppParts {
        dir: tempfile::tempdir().unwrap(),
        database_url: crate::postgres::fresh_database().await,
    };
    spawn_app_with_dir(parts, workers, tweak).await
}

/// A server on an existing store (a stopped app's), with `workers` workers.
pub async fn spawn_app_with_dir(parts: TestAppParts, workers: usize, tweak: impl FnOnce(&mut ServeConfig)) -> TestApp {
    let TestAppParts { dir, database_url } = parts;
    let mut config = ServeConfig::new(dir.path(), "127.0.0.1:0");
    if let Some(url) = &database_url {
        config.queue.database_url = Some(url.clone());
        config.queue.payload_dir = Some(dir.path().to_path_buf());
    }
    tweak(&mut config);
    let app = Application::build(config).await.expect("the app builds");
    let client = Client::new(&format!("http://{}", app.local_addr()));
    let state = app.state().clone();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until(workers, async {
        let _ = rx.await;
    }));
    TestApp {
        client,
        state: Some(state),
        dir,
        database_url,
        stop: Some(tx),
        server: Some(server),
    }
}

/// Open the store of a stopped app's data directory. `Application::run_until` releases the
/// lock before it returns, but sibling tests in this binary spawn child processes
/// (`bopah tabular solve`, the restart tests' servers): between its fork and its exec a child
/// holds a copy of every descriptor, the lock's included, so for that moment the directory
/// still reads as in use. Retry `InUse` for up to 5 s; any other error, or a lock still held
/// after that, fails.
pub async fn reopen_store(parts: &TestAppParts) -> Result<bopah::store::Store, bopah::store::StoreError> {
    let deadline = Instant::now() + Duration::from_secs(5);
    let database = bopah::store::Database::from_url(parts.database_url.as_deref())?;
    loop {
        match bopah::store::Store::open_with(&database, parts.dir.path()).await {
            Err(bopah::store::StoreError::InUse(_)) if Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(20)).await
            }
            other => return other,
        }
    }
}

/// What is left of a stopped app: its data directory (removed when dropped) and its
/// PostgreSQL database, if any.
pub struct TestAppParts {
    pub dir: tempfile::TempDir,
    pub database_url: Option<String>,
}

impl TestApp {
    /// Stop gracefully, wait for the server, and hand back the data directory.
    pub async fn stop_keeping_dir(mut self) -> TestAppParts {
        self.state.take();
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.server.take() {
            h.await.unwrap().unwrap();
        }
        let TestApp { dir, database_url, .. } = self;
        TestAppParts { dir, database_url }
    }

    /// Stop gracefully and wait for the server.
    pub async fn stop(mut self) {
        self.state.take();
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.server.take() {
            h.await.unwrap().unwrap();
        }
    }

    /// The app's database.
    pub fn pool(&self) -> sqlx::AnyPool {
        self.state.as_ref().expect("a running app").store.pool.clone()
    }

    /// Which database the app runs on.
    pub fn backend(&self) -> bopah::store::Backend {
        self.state.as_ref().expect("a running app").store.backend
    }

    /// The app's job queue.
    pub fn queue(&self) -> std::sync::Arc<bopah::jobs::JobQueue> {
        self.state.as_ref().expect("a running app").queue.clone()
    }

    /// Run every queued job to its end on this task, as a worker would (in an app spawned
    /// with `workers = 0`, no worker competes for them); the ids in the order they ran.
    pub async fn run_pending_jobs(&self) -> Vec<String> {
        let queue = self.queue();
        let mut ran = Vec::new();
        loop {
            match bopah::jobs::worker::try_execute_job(&queue)
                .await
                .expect("the store answers")
            {
                bopah::jobs::worker::Executed::Job(id) => ran.push(id),
                bopah::jobs::worker::Executed::EmptyQueue => return ran,
            }
        }
    }

    /// The app's router, to call without a socket (`tower::ServiceExt::oneshot`).
    pub fn router(&self) -> axum::Router {
        bopah::api::router(self.state.clone().expect("a running app"))
    }

    /// A request through the router, without a socket (what validation tests use; SSE, restart
    /// and kill tests go over TCP through [`TestApp::client`]).
    pub async fn request(&self, req: axum::http::Request<axum::body::Body>) -> Reply {
        use tower::ServiceExt;
        let res = self.router().oneshot(req).await.unwrap();
        let (status, headers) = (res.status().as_u16(), res.headers().clone());
        let body = http_body_util::BodyExt::collect(res.into_body())
            .await
            .unwrap()
            .to_bytes();
        Reply { status, headers, body }
    }

    /// [`TestApp::request`] of a method, path, optional content type and body.
    pub async fn send(
        &self,
        method: Method,
        path: &str,
        content_type: Option<&str>,
        body: impl Into<axum::body::Bytes>,
    ) -> Reply {
        self.send_as(None, method, path, content_type, body).await
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> Reply {
        self.send(Method::POST, path, Some("application/json"), body.to_string())
            .await
    }

    pub async fn delete(&self, path: &str) -> Reply {
        self.send(Method::DELETE, path, None, axum::body::Bytes::new()).await
    }

    pub async fn upload(&self, query: &str, content_type: Option<&str>, body: impl Into<axum::body::Bytes>) -> Reply {
        self.send(Method::POST, &format!("/v1/datasets?{query}"), content_type, body)
            .await
    }

    /// Upload the fixture's `N100` trajectories (S = 50, A = 4) and return the dataset id.
    pub async fn upload_fixture(&self, key: &str) -> String {
        let r = self
            .upload(
                &format!("name={key}&format=jsonl&states=50&actions=4"),
                Some("application/x-ndjson"),
                jsonl(&fixture_rows(key)),
            )
            .await;
        assert_eq!(r.status, 201, "{}", r.text());
        r.json()["id"].as_str().unwrap().to_string()
    }

    pub async fn submit(&self, dataset_id: &str, algorithm: &str, params: Value) -> Reply {
        self.post_json(
            "/v1/jobs",
            &json!({"dataset_id": dataset_id, "algorithm": algorithm, "params": params, "seed": 7}),
        )
        .await
    }

    pub async fn get(&self, path: &str) -> Reply {
        self.send(Method::GET, path, None, axum::body::Bytes::new()).await
    }

    /// Poll the job until `done(job)` or panic after `timeout`.
    pub async fn wait_for(&self, job_id: &str, timeout: Duration, done: impl Fn(&Value) -> bool) -> Value {
        let start = Instant::now();
        loop {
            let job = self.get(&format!("/v1/jobs/{job_id}")).await.json();
            if done(&job) {
                return job;
            }
            assert!(start.elapsed() < timeout, "job did not get there in {timeout:?}: {job}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    pub async fn wait_finished(&self, job_id: &str) -> Value {
        self.wait_for(job_id, Duration::from_secs(120), |j| {
            matches!(j["status"].as_str(), Some("succeeded" | "failed" | "canceled"))
        })
        .await
    }

    /// (datasets listed, jobs listed, payload files on disk).
    pub async fn stored(&self) -> (usize, i64, usize) {
        let datasets = self.get("/v1/datasets").await.json()["datasets"]
            .as_array()
            .unwrap()
            .len();
        let jobs = self.get("/v1/jobs").await.json()["total"].as_i64().unwrap();
        let files = ["uploads", "datasets", "policies"]
            .iter()
            .map(|d| std::fs::read_dir(self.dir.path().join(d)).unwrap().count())
            .sum();
        (datasets, jobs, files)
    }
}

/// [`TestApp::request`] as status, headers and the JSON body (null if none).
pub async fn oneshot(
    app: &TestApp,
    req: axum::http::Request<axum::body::Body>,
) -> (axum::http::StatusCode, axum::http::HeaderMap, Value) {
    let r = app.request(req).await;
    let json = r.json();
    (axum::http::StatusCode::from_u16(r.status).unwrap(), r.headers, json)
}

/// A server with `--auth keys` and no worker (run its jobs with [`TestApp::run_pending_jobs`]).
pub async fn spawn_app_with_keys() -> TestApp {
    spawn_app_with(0, |c| c.auth = bopah::config::AuthMode::Keys).await
}

impl TestApp {
    /// A new key of `tenant` with `role`, stored as `bopah keys create` stores it.
    pub async fn make_key(&self, tenant: &str, role: bopah::auth::Role) -> bopah::auth::NewKey {
        let secret = bopah::store::api_keys::server_secret(self.dir.path()).unwrap();
        let key = bopah::auth::NewKey::generate();
        bopah::store::api_keys::insert(&self.pool(), tenant, role, &key, &secret)
            .await
            .unwrap();
        key
    }

    /// [`TestApp::send`] with `Authorization: Bearer key` (none with `None`).
    pub async fn send_as(
        &self,
        key: Option<&str>,
        method: Method,
        path: &str,
        content_type: Option<&str>,
        body: impl Into<axum::body::Bytes>,
    ) -> Reply {
        let mut req = axum::http::Request::builder().method(method).uri(path);
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        if let Some(key) = key {
            req = req.header("authorization", format!("Bearer {key}"));
        }
        self.request(req.body(axum::body::Body::from(body.into())).unwrap())
            .await
    }
}
