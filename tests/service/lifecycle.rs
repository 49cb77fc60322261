//! A job's life: cancel (queued and running), deleting a dataset in use, the event stream,
//! filters, determinism by seed, metrics.

use std::time::Duration;

use serde_json::{json, Value};

use crate::helpers::{on_postgres, reopen_store, spawn_app, spawn_app_with};

/// A BOPAH job on the fixture that runs for seconds (per-state alpha, 20,000 steps).
fn long_bopah() -> Value {
    json!({"dof": "per-state", "max_iterations": 20000, "absorbing_state": 49})
}

/// The cancel point is the test's: the job's thread reports each progress step to an observer
/// the test installed, and once armed the observer holds the job at a step until the test has
/// sent the cancel. The job must then stop at that very check: no later step is reported.
/// Until it is armed the observer paces the job (a few milliseconds a step), so that however
/// fast the machine, the job is still running when the test arms it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_job_stops_at_the_check_after_its_cancel_and_a_queued_one_at_once() {
    use std::sync::atomic::{AtomicU8, Ordering};
    use std::sync::{mpsc, Arc, Mutex};
    const PACE: u8 = 0;
    const HOLD: u8 = 1;
    const RECORD: u8 = 2;
    let app = spawn_app_with(1, |_| {}).await;
    let mode = Arc::new(AtomicU8::new(PACE));
    let (step_tx, steps) = mpsc::channel::<u64>();
    let (go, go_rx) = mpsc::channel::<()>();
    let go_rx = Mutex::new(go_rx);
    let observed = mode.clone();
    app.queue()
        .observe_progress(Arc::new(move |_, step| match observed.load(Ordering::SeqCst) {
            HOLD => {
                observed.store(RECORD, Ordering::SeqCst);
                step_tx.send(step).unwrap();
                go_rx.lock().unwrap().recv().unwrap();
            }
            RECORD => step_tx.send(step).unwrap(),
            _ => std::thread::sleep(Duration::from_millis(3)),
        }));
    let ds = app.upload_fixture("N100").await;
    let running = app.submit(&ds, "bopah", long_bopah()).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let queued = app.submit(&ds, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    // Its speed and expected end, once two progress reports give a rate: the ETA is the
    // remaining iterations at that speed.
    let job = app
        .wait_for(&running, Duration::from_secs(60), |j| {
            j["status"] == "running" && j["progress"]["steps_per_second"].is_number()
        })
        .await;
    let p = &job["progress"];
    let (rate, eta) = (
        p["steps_per_second"].as_f64().unwrap(),
        p["eta_seconds"].as_f64().unwrap(),
    );
    let left = (p["total"].as_i64().unwrap() - p["step"].as_i64().unwrap()) as f64;
    assert!(rate > 0.0 && (eta - left / rate).abs() < 1e-6 * (1.0 + eta), "{p}");
    // The single worker is busy, so the second job is still queued: canceled at once.
    let r = app.post_json(&format!("/v1/jobs/{queued}/cancel"), &json!({})).await;
    assert_eq!(
        (r.status, r.json()["status"].as_str()),
        (200, Some("canceled")),
        "{}",
        r.text()
    );
    // Hold the running job at its next step, cancel it there, then let it go on.
    mode.store(HOLD, Ordering::SeqCst);
    let (held, steps) = tokio::task::spawn_blocking(move || (steps.recv_timeout(Duration::from_secs(60)), steps))
        .await
        .unwrap();
    let Ok(held) = held else {
        let job = app.get(&format!("/v1/jobs/{running}")).await.json();
        panic!("the job reached no other step in 60 s: {job}");
    };
    let r = app.post_json(&format!("/v1/jobs/{running}/cancel"), &json!({})).await;
    assert_eq!(r.status, 202, "{}", r.text());
    go.send(()).unwrap();
    let job = app
        .wait_for(&running, Duration::from_secs(60), |j| j["status"] != "running")
        .await;
    assert_eq!(job["status"], "canceled", "{job}");
    assert_eq!(job["error"]["code"], "canceled");
    let later: Vec<u64> = steps.try_iter().collect();
    assert!(later.is_empty(), "held at step {held}, the job went on to {later:?}");
    assert!(job["policy_id"].is_null());
    let r = app.get(&format!("/v1/jobs/{running}/result")).await;
    assert_eq!((r.status, r.error_code().as_str()), (409, "no_result"));
    let again = app.post_json(&format!("/v1/jobs/{running}/cancel"), &json!({})).await;
    assert_eq!((again.status, again.error_code().as_str()), (409, "job_finished"));
    // The canceled queued job never ran: the worker is idle and finds nothing to claim.
    let q = app.get(&format!("/v1/jobs/{queued}")).await.json();
    assert_eq!(
        (q["status"].as_str(), q["attempts"].as_i64()),
        (Some("canceled"), Some(0))
    );
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dataset_in_use_cannot_be_deleted_and_finished_jobs_outlive_it() {
    let app = spawn_app_with(0, |_| {}).await;
    let ds = app.upload_fixture("N10").await;
    let job = app.submit(&ds, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let r = app.delete(&format!("/v1/datasets/{ds}")).await;
    assert_eq!((r.status, r.error_code().as_str()), (409, "dataset_in_use"));
    assert_eq!(app.get(&format!("/v1/datasets/{ds}")).await.status, 200);
    app.post_json(&format!("/v1/jobs/{job}/cancel"), &json!({})).await;
    let r = app.delete(&format!("/v1/datasets/{ds}")).await;
    assert_eq!(r.status, 204, "{}", r.text());
    assert_eq!(app.get(&format!("/v1/datasets/{ds}")).await.status, 404);
    assert_eq!(std::fs::read_dir(app.dir.path().join("datasets")).unwrap().count(), 0);
    assert_eq!(
        app.get(&format!("/v1/jobs/{job}")).await.json()["dataset_id"],
        ds.as_str()
    );
    let r = app.submit(&ds, "basic-rl", json!({})).await;
    assert_eq!((r.status, r.error_code().as_str()), (404, "not_found"));
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_stream_progress_then_the_final_status() {
    let app = spawn_app().await;
    let ds = app.upload_fixture("N100").await;
    let job = app
        .submit(
            &ds,
            "bopah",
            json!({"dof": "per-state", "max_iterations": 5000, "absorbing_state": 49}),
        )
        .await
        .json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let r = app.get(&format!("/v1/jobs/{job}/events")).await;
    assert_eq!(r.status, 200);
    assert!(r.headers["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/event-stream"));
    let text = r.text();
    let events: Vec<(String, Value)> = text
        .split("\n\n")
        .filter_map(|block| {
            let kind = block.lines().find_map(|l| l.strip_prefix("event: "))?;
            let data = block.lines().find_map(|l| l.strip_prefix("data: "))?;
            Some((kind.to_string(), serde_json::from_str(data).unwrap()))
        })
        .collect();
    let (last_kind, last) = events.last().expect("at least one event");
    assert_eq!(
        (last_kind.as_str(), last["status"].as_str()),
        ("status", Some("succeeded")),
        "{text}"
    );
    assert!(events[..events.len() - 1].iter().all(|(k, _)| k == "progress"));
    let steps: Vec<i64> = events
        .iter()
        .map(|(_, j)| j["progress"]["step"].as_i64().unwrap())
        .collect();
    assert!(
        steps.windows(2).all(|w| w[0] <= w[1]),
        "progress goes forward: {steps:?}"
    );
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_dataset_params_and_seed_give_the_same_policy_and_alpha() {
    // No workers: the test runs the queue itself, one job after the other.
    let app = spawn_app_with(0, |_| {}).await;
    let ds = app.upload_fixture("N100").await;
    let params = json!({"dof": "per-state", "profile": "paper", "absorbing_state": 49});
    let a = app.submit(&ds, "bopah", params.clone()).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let b = app.submit(&ds, "bopah", params).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(app.run_pending_jobs().await, [a.clone(), b.clone()]);
    let (ja, jb) = (app.wait_finished(&a).await, app.wait_finished(&b).await);
    assert_eq!(ja["status"], "succeeded", "{ja}");
    let (ra, rb) = (
        app.get(&format!("/v1/jobs/{a}/result")).await.json(),
        app.get(&format!("/v1/jobs/{b}/result")).await.json(),
    );
    assert_eq!(ra["alpha"], rb["alpha"]);
    assert_eq!(ra["validation_curve"], rb["validation_curve"]);
    let pa = app
        .get(&format!("/v1/policies/{}/download", ja["policy_id"].as_str().unwrap()))
        .await
        .json();
    let pb = app
        .get(&format!("/v1/policies/{}/download", jb["policy_id"].as_str().unwrap()))
        .await
        .json();
    assert_eq!(pa["probabilities"], pb["probabilities"]);

    // Filters and the page; a filter that is no status or algorithm is refused, naming it.
    let all = app.get("/v1/jobs?status=succeeded&algorithm=bopah").await.json();
    assert_eq!(all["total"], 2);
    assert_eq!(app.get("/v1/jobs?algorithm=klac").await.json()["total"], 0);
    for (query, field) in [("status=done", "status"), ("algorithm=ppo", "algorithm")] {
        let r = app.get(&format!("/v1/jobs?{query}")).await;
        assert_eq!((r.status, r.error_code().as_str()), (400, "invalid_query"), "{query}");
        assert_eq!(r.json()["error"]["field"], field);
    }
    let page = app.get("/v1/jobs?limit=1&offset=1").await.json();
    assert_eq!(
        (page["jobs"].as_array().unwrap().len(), page["jobs"][0]["id"].as_str()),
        (1, Some(a.as_str()))
    );
    assert_eq!(
        app.get(&format!("/v1/jobs?dataset_id={}", uuid::Uuid::new_v4()))
            .await
            .json()["total"],
        0
    );

    let metrics = app.get("/metrics").await.text();
    assert!(metrics.contains("bopah_jobs{status=\"succeeded\"} 2"), "{metrics}");
    assert!(metrics.contains("bopah_datasets 1"));
    assert!(
        metrics.contains("bopah_http_request_duration_seconds_count{method=\"POST\",route=\"/v1/jobs\"} 2"),
        "{metrics}"
    );
    assert_eq!(app.get("/healthz").await.json()["status"], "ok");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_graceful_stop_ends_event_streams_and_requeues_the_running_job() {
    let app = spawn_app_with(1, |_| {}).await;
    let ds = app.upload_fixture("N100").await;
    let job = app.submit(&ds, "bopah", long_bopah()).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    app.wait_for(&job, Duration::from_secs(60), |j| j["status"] == "running")
        .await;
    let client = app.client.clone();
    let path = format!("/v1/jobs/{job}/events");
    let stream = tokio::spawn(async move { client.get(&path).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let parts = tokio::time::timeout(Duration::from_secs(5), app.stop_keeping_dir())
        .await
        .expect("the server stops within the grace period despite an open event stream");
    let events = tokio::time::timeout(Duration::from_secs(2), stream)
        .await
        .expect("the stream ended");
    assert!(events.unwrap().is_ok());
    let store = reopen_store(&parts).await.unwrap();
    let row = bopah::store::jobs::get(&store.pool, &job).await.unwrap().unwrap();
    assert_eq!(
        (row.status.as_str(), row.attempts),
        ("queued", 0),
        "requeued, the attempt not counted"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn start_up_removes_payload_files_no_row_refers_to_and_keeps_the_rest() {
    if on_postgres() {
        // A shared payload directory keeps young unreferenced files (another process's
        // uploads in flight): tests/store.rs checks that rule.
        return;
    }
    let app = spawn_app_with(0, |_| {}).await;
    let ds = app.upload_fixture("N10").await;
    let parts = app.stop_keeping_dir().await;
    let dir = &parts.dir;
    // What a crash between writing a file and committing its row leaves behind.
    for orphan in ["datasets/orphan.jsonl", "policies/orphan.json", "uploads/x.part"] {
        std::fs::write(dir.path().join(orphan), b"{}").unwrap();
    }
    let store = reopen_store(&parts).await.unwrap();
    for orphan in ["datasets/orphan.jsonl", "policies/orphan.json", "uploads/x.part"] {
        assert!(!dir.path().join(orphan).exists(), "{orphan} is still there");
    }
    let row = bopah::store::datasets::get(&store.pool, &ds).await.unwrap().unwrap();
    assert!(
        store.path_of(&row.path).exists(),
        "the registered dataset's file is kept"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_server_on_the_same_data_directory_is_refused() {
    if on_postgres() {
        // Many servers share a PostgreSQL store by design; the lock is the embedded store's.
        return;
    }
    let app = spawn_app_with(0, |_| {}).await;
    let second = bopah::store::Store::open(app.dir.path()).await;
    assert!(matches!(second, Err(bopah::store::StoreError::InUse(_))), "{second:?}");
    let parts = app.stop_keeping_dir().await;
    assert!(reopen_store(&parts).await.is_ok(), "free again once stopped");
}

/// A job runs the spec accepted at submission (its params validated, every default resolved
/// and shown in the job), not its params parsed again: a spec changed in the store after
/// submission is what the worker runs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_runs_the_spec_stored_at_submission() {
    let app = spawn_app_with(0, |_| {}).await;
    let ds = app.upload_fixture("N10").await;
    let submitted = app.submit(&ds, "bopah", json!({"absorbing_state": 49})).await.json();
    let id = submitted["id"].as_str().unwrap().to_string();
    let spec = &submitted["spec"]["tabular"];
    assert_eq!(spec["gamma"], 0.95, "{submitted}");
    assert_eq!(spec["absorbing_state"], 49);
    let config = &spec["algorithm"]["bopah"]["config"];
    assert_eq!(
        (config["profile"].as_str(), config["max_iterations"].as_u64()),
        (Some("reference"), Some(3000))
    );
    // The stored spec, changed behind the API's back: at most 2 hypergradient steps.
    let mut changed = submitted["spec"].clone();
    changed["tabular"]["algorithm"]["bopah"]["config"]["max_iterations"] = json!(2);
    sqlx::query("UPDATE jobs SET spec = $1 WHERE id = $2")
        .bind(changed.to_string())
        .bind(&id)
        .execute(&app.pool())
        .await
        .unwrap();
    assert_eq!(app.run_pending_jobs().await, std::slice::from_ref(&id));
    let result = app.get(&format!("/v1/jobs/{id}/result")).await.json();
    let iterations = result["iterations"].as_u64().unwrap();
    assert!(iterations <= 2, "ran {iterations} steps: {result}");
    assert_eq!(app.get(&format!("/v1/jobs/{id}")).await.json()["spec"], changed);
    app.stop().await;
}

/// Datasets are listed newest first and paged like jobs: `limit` and `offset` pick the page,
/// `total` counts them all, and a bad page is a 400 naming its parameter.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn datasets_are_listed_in_pages() {
    let app = crate::helpers::spawn_app_with(0, |_| {}).await;
    let mut ids = Vec::new();
    for _ in 0..3 {
        ids.push(app.upload_fixture("N10").await);
    }
    let page = |q: &str| {
        let app = &app;
        let q = q.to_string();
        async move { app.get(&format!("/v1/datasets?{q}")).await }
    };
    let listed = |r: &bopah::http_client::Reply| -> Vec<String> {
        r.json()["datasets"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d["id"].as_str().unwrap().to_string())
            .collect()
    };
    let all = page("").await;
    assert_eq!(
        (all.json()["total"].as_i64(), all.json()["limit"].as_i64()),
        (Some(3), Some(50))
    );
    let mut sorted = listed(&all);
    sorted.sort();
    ids.sort();
    assert_eq!(sorted, ids);
    let first = page("limit=2").await;
    let rest = page("limit=2&offset=2").await;
    assert_eq!((listed(&first).len(), listed(&rest).len()), (2, 1));
    assert_eq!(
        [listed(&first), listed(&rest)].concat(),
        listed(&all),
        "pages in the same order"
    );
    for (q, field) in [("limit=0", "limit"), ("offset=-1", "offset"), ("sort=name", "sort")] {
        let r = page(q).await;
        assert_eq!((r.status, r.error_code().as_str()), (400, "invalid_query"), "{q}");
        assert_eq!(r.json()["error"]["field"], field, "{q}");
    }
    app.stop().await;
}
