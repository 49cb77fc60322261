//! API conventions a generated client relies on: problem details on request, paged listings,
//! deletes that take their files, idempotent retries, resumable event streams.

use axum::body::Body;
use axum::http::{Method, Request};
use serde_json::{json, Value};

use super::helpers::*;
use bopah::http_client::Reply;

const MISSING: &str = "00000000-0000-4000-8000-000000000000";

async fn with_accept(app: &TestApp, method: Method, path: &str, accept: &str, body: &str) -> Reply {
    app.request(
        Request::builder()
            .method(method)
            .uri(path)
            .header("accept", accept)
            .header("content-type", "application/x-ndjson")
            .body(Body::from(body.to_string()))
            .unwrap(),
    )
    .await
}

#[tokio::test]
async fn errors_come_as_problem_details_when_asked_for_and_as_before_otherwise() {
    let app = spawn_app().await;
    let path = format!("/v1/datasets/{MISSING}");
    let r = with_accept(&app, Method::GET, &path, "application/problem+json", "").await;
    assert_eq!(r.status, 404);
    assert_eq!(r.headers["content-type"], "application/problem+json");
    let p = r.json();
    assert_eq!(
        (&p["type"], &p["title"], &p["status"], &p["code"], &p["instance"]),
        (
            &json!("about:blank"),
            &json!("Not Found"),
            &json!(404),
            &json!("not_found"),
            &json!(path)
        )
    );
    assert!(p["detail"].as_str().unwrap().contains(MISSING));

    // An upload refused at a row: field and row are extension members.
    let rows = "{\"episode\": 0, \"state\": 0, \"action\": 0, \"reward\": 0.0, \"next_state\": 1, \"terminal\": false}\n\
                {\"episode\": 0, \"state\": 1, \"action\": 0, \"reward\": \"x\", \"next_state\": 1, \"terminal\": true}\n";
    let upload = "/v1/datasets?name=bad&format=jsonl";
    let plain = with_accept(&app, Method::POST, upload, "application/json", rows).await;
    let problem = with_accept(
        &app,
        Method::POST,
        upload,
        "application/json, application/problem+json",
        rows,
    )
    .await;
    assert_eq!((plain.status, problem.status), (422, 422));
    let (e, p) = (plain.json()["error"].clone(), problem.json());
    assert_eq!(
        (&p["code"], &p["field"], &p["row"], &p["detail"]),
        (&e["code"], &e["field"], &e["row"], &e["message"])
    );
    assert_eq!(p["row"], 2);

    // The framework's own refusals too; q=0 refuses the type; successes are untouched.
    let r = with_accept(&app, Method::GET, "/v2/nothing", "application/problem+json", "").await;
    assert_eq!((r.status, r.json()["code"].clone()), (404, json!("unknown_route")));
    let r = with_accept(&app, Method::GET, &path, "application/problem+json;q=0", "").await;
    assert_eq!(r.headers["content-type"], "application/json");
    assert_eq!(r.json()["error"]["code"], "not_found");
    let r = with_accept(&app, Method::GET, "/healthz", "application/problem+json", "").await;
    assert_eq!(r.status, 200);
    assert_ne!(r.headers["content-type"], "application/problem+json");
    let _: Value = r.json();
    app.stop().await;
}

fn policy_files(app: &TestApp) -> usize {
    std::fs::read_dir(app.dir.path().join("policies")).unwrap().count()
}

#[tokio::test]
async fn policies_are_paged_and_policies_and_finished_jobs_delete_with_their_files() {
    let app = spawn_app_with(0, |_| {}).await;
    let ds = app.upload_fixture("N10").await;
    let mut jobs = Vec::new();
    for _ in 0..3 {
        jobs.push(
            app.submit(&ds, "basic-rl", json!({})).await.json()["id"]
                .as_str()
                .unwrap()
                .to_string(),
        );
    }
    // Queued: not deletable.
    let r = app.delete(&format!("/v1/jobs/{}", jobs[0])).await;
    assert_eq!((r.status, r.error_code()), (409, "job_not_finished".into()));
    assert_eq!(app.run_pending_jobs().await.len(), 3);
    let policy_of = |j: Value| j["policy_id"].as_str().unwrap().to_string();
    let mut policies = Vec::new();
    for j in &jobs {
        policies.push(policy_of(app.get(&format!("/v1/jobs/{j}")).await.json()));
    }
    assert_eq!(policy_files(&app), 3);

    // Pages: newest first, total counts all, pages do not overlap.
    let all = app.get("/v1/policies").await.json();
    assert_eq!(
        (all["total"].as_i64(), all["limit"].as_i64(), all["offset"].as_i64()),
        (Some(3), Some(50), Some(0))
    );
    let ids = |page: &Value| -> Vec<String> {
        page["policies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["id"].as_str().unwrap().to_string())
            .collect()
    };
    let listed = ids(&all);
    let mut sorted = listed.clone();
    sorted.sort();
    let mut expected = policies.clone();
    expected.sort();
    assert_eq!(sorted, expected);
    let first = ids(&app.get("/v1/policies?limit=2").await.json());
    let rest = ids(&app.get("/v1/policies?limit=2&offset=2").await.json());
    assert_eq!([first, rest].concat(), listed);
    let bad = app.get("/v1/policies?limit=0").await;
    assert_eq!(
        (bad.status, bad.error_code(), bad.json()["error"]["field"].clone()),
        (400, "invalid_query".into(), json!("limit"))
    );

    // A policy goes with its file; its job stays.
    let act = |p: &str| format!("/v1/policies/{p}/act");
    assert_eq!(
        app.post_json(&act(&policies[0]), &json!({"states": [0]})).await.status,
        200
    );
    assert_eq!(app.delete(&format!("/v1/policies/{}", policies[0])).await.status, 204);
    assert_eq!(app.get(&format!("/v1/policies/{}", policies[0])).await.status, 404);
    assert_eq!(
        app.post_json(&act(&policies[0]), &json!({"states": [0]})).await.status,
        404,
        "not served from memory"
    );
    assert_eq!(app.get(&format!("/v1/jobs/{}", jobs[0])).await.status, 200);
    assert_eq!(policy_files(&app), 2);
    assert_eq!(app.delete(&format!("/v1/policies/{}", policies[0])).await.status, 404);

    // A finished job goes with its result, its policy and the policy's file.
    assert_eq!(app.delete(&format!("/v1/jobs/{}", jobs[1])).await.status, 204);
    for path in [
        format!("/v1/jobs/{}", jobs[1]),
        format!("/v1/jobs/{}/result", jobs[1]),
        format!("/v1/policies/{}", policies[1]),
    ] {
        assert_eq!(app.get(&path).await.status, 404, "{path}");
    }
    assert_eq!(policy_files(&app), 1);
    assert_eq!(app.get("/v1/policies").await.json()["total"], 1);
    assert_eq!(app.get("/v1/jobs").await.json()["total"], 2);
    assert_eq!(app.delete(&format!("/v1/jobs/{}", jobs[1])).await.status, 404);
    // The job whose policy was deleted first deletes too.
    assert_eq!(app.delete(&format!("/v1/jobs/{}", jobs[0])).await.status, 204);
    app.stop().await;
}

async fn post_with_key(app: &TestApp, path: &str, key: &str, content_type: &str, body: String) -> Reply {
    app.request(
        Request::builder()
            .method(Method::POST)
            .uri(path)
            .header("idempotency-key", key)
            .header("content-type", content_type)
            .body(Body::from(body))
            .unwrap(),
    )
    .await
}

#[tokio::test]
async fn an_idempotent_retry_gets_the_first_answer_and_creates_nothing() {
    let app = spawn_app_with(0, |_| {}).await;
    let rows = jsonl(&fixture_rows("N10"));
    let upload = "/v1/datasets?name=k&format=jsonl&states=50&actions=4";
    let first = post_with_key(&app, upload, "upload-1", "application/x-ndjson", rows.clone()).await;
    assert_eq!(first.status, 201, "{}", first.text());
    let again = post_with_key(&app, upload, "upload-1", "application/x-ndjson", rows.clone()).await;
    assert_eq!((again.status, again.json()), (201, first.json()));
    assert_eq!(again.headers["location"], first.headers["location"]);
    assert_eq!(again.headers["idempotent-replayed"], "true");
    assert_eq!(app.stored().await, (1, 0, 1), "one dataset, one file");
    // The same key with another upload (other rows, or another name) is refused; nothing stored.
    let other_rows = jsonl(&fixture_rows("N10")[1..]);
    let r = post_with_key(&app, upload, "upload-1", "application/x-ndjson", other_rows).await;
    assert_eq!((r.status, r.error_code()), (409, "idempotency_key_reused".into()));
    let renamed = "/v1/datasets?name=k2&format=jsonl&states=50&actions=4";
    let r = post_with_key(&app, renamed, "upload-1", "application/x-ndjson", rows.clone()).await;
    assert_eq!((r.status, r.error_code()), (409, "idempotency_key_reused".into()));
    assert_eq!(app.stored().await, (1, 0, 1));
    // Another key is another upload.
    assert_eq!(
        post_with_key(&app, upload, "upload-2", "application/x-ndjson", rows)
            .await
            .status,
        201
    );
    assert_eq!(app.stored().await, (2, 0, 2));

    // Jobs: the same key and request queue one job; params are compared as JSON, not text.
    let ds = first.json()["id"].as_str().unwrap().to_string();
    let body =
        |params: &str| format!(r#"{{"dataset_id": "{ds}", "algorithm": "basic-rl", "params": {params}, "seed": 3}}"#);
    let a = post_with_key(
        &app,
        "/v1/jobs",
        "job-1",
        "application/json",
        body(r#"{"gamma": 0.9, "kappa": 1}"#),
    )
    .await;
    assert_eq!(a.status, 422, "kappa is not basic-rl's: a refusal is not stored");
    let a = post_with_key(&app, "/v1/jobs", "job-1", "application/json", body(r#"{"gamma": 0.9}"#)).await;
    assert_eq!(a.status, 202, "{}", a.text());
    let b = post_with_key(
        &app,
        "/v1/jobs",
        "job-1",
        "application/json",
        body(r#"{ "gamma" : 0.9 }"#),
    )
    .await;
    assert_eq!((b.status, b.json()), (202, a.json()));
    assert_eq!(app.get("/v1/jobs").await.json()["total"], 1);
    let c = post_with_key(&app, "/v1/jobs", "job-1", "application/json", body(r#"{"gamma": 0.8}"#)).await;
    assert_eq!((c.status, c.error_code()), (409, "idempotency_key_reused".into()));
    // Once the job has run, the replay is still the first answer (queued), not its state now.
    app.run_pending_jobs().await;
    let d = post_with_key(&app, "/v1/jobs", "job-1", "application/json", body(r#"{"gamma": 0.9}"#)).await;
    assert_eq!((d.status, d.json()["status"].clone()), (202, json!("queued")));
    assert_eq!(app.get("/v1/jobs").await.json()["total"], 1);

    // A malformed key is a 400 naming the header, before anything is read or stored.
    for bad in ["", &"k".repeat(256), "has space"] {
        let r = post_with_key(&app, "/v1/jobs", bad, "application/json", body("{}")).await;
        assert_eq!(
            (r.status, r.error_code(), r.json()["error"]["field"].clone()),
            (400, "invalid_header".into(), json!("Idempotency-Key")),
            "{bad:?}"
        );
    }
    assert_eq!(app.get("/v1/jobs").await.json()["total"], 1);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn racing_requests_with_one_key_create_one_job() {
    let app = spawn_app_with(0, |_| {}).await;
    let ds = app.upload_fixture("N10").await;
    let body = format!(r#"{{"dataset_id": "{ds}", "algorithm": "basic-rl", "seed": 1}}"#);
    let replies = futures_util::future::join_all(
        (0..8).map(|_| post_with_key(&app, "/v1/jobs", "race", "application/json", body.clone())),
    )
    .await;
    let first = replies[0].json();
    for r in &replies {
        assert_eq!((r.status, r.json()), (202, first.clone()));
    }
    assert_eq!(app.get("/v1/jobs").await.json()["total"], 1);
    app.stop().await;
}

/// The `id:` and `data:` of each event in an SSE body.
fn events(text: &str) -> Vec<(String, Value)> {
    text.split("\n\n")
        .filter(|e| e.contains("data:"))
        .map(|e| {
            let field = |name: &str| {
                e.lines()
                    .find_map(|l| l.strip_prefix(name))
                    .map(|v| v.trim().to_string())
                    .unwrap_or_default()
            };
            (field("id:"), serde_json::from_str(&field("data:")).unwrap())
        })
        .collect()
}

/// The first event of a job's stream, then the stream is dropped (a client that disconnects).
async fn first_event(app: &TestApp, job: &str) -> (String, Value) {
    use http_body_util::BodyExt;
    use tower::ServiceExt;
    let req = Request::get(format!("/v1/jobs/{job}/events"))
        .body(Body::empty())
        .unwrap();
    let mut body = app.router().oneshot(req).await.unwrap().into_body();
    let mut text = String::new();
    while !text.contains("\n\n") {
        let frame = body.frame().await.expect("an event").unwrap();
        if let Ok(data) = frame.into_data() {
            text.push_str(&String::from_utf8_lossy(&data));
        }
    }
    events(&text).remove(0)
}

async fn reconnect(app: &TestApp, job: &str, last_event_id: &str) -> Vec<(String, Value)> {
    let req = Request::get(format!("/v1/jobs/{job}/events"))
        .header("last-event-id", last_event_id)
        .body(Body::empty())
        .unwrap();
    events(&app.request(req).await.text())
}

#[tokio::test]
async fn event_streams_carry_ids_and_a_reconnect_resumes_without_loss() {
    let app = spawn_app_with(0, |_| {}).await;
    let ds = app.upload_fixture("N10").await;
    let job = app.submit(&ds, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let (queued_id, queued) = first_event(&app, &job).await;
    assert_eq!(queued["status"], "queued");
    assert_eq!(queued_id.len(), 16);
    // While the client is away, the job runs to its end.
    app.run_pending_jobs().await;
    let resumed = reconnect(&app, &job, &queued_id).await;
    let (final_id, last) = resumed.last().cloned().expect("the final state");
    assert_eq!(last["status"], "succeeded");
    assert!(
        resumed.iter().all(|(id, _)| id != &queued_id),
        "the seen state is not sent again"
    );
    // The same final state has the same id; after it there is nothing more to send.
    let fresh = events(&app.get(&format!("/v1/jobs/{job}/events")).await.text());
    assert_eq!(fresh.len(), 1);
    assert_eq!(fresh[0], (final_id.clone(), last));
    assert!(reconnect(&app, &job, &final_id).await.is_empty());
    // An unknown id is a fresh start.
    assert_eq!(reconnect(&app, &job, "not-an-event").await.len(), 1);
    app.stop().await;
}
