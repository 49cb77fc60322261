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
