//! The OpenAPI document: the committed `openapi/openapi.json` equals what the router generates,
//! `/openapi.json` serves it, and every documented path answers a request with a documented
//! status (never a missing route).

use serde_json::{json, Value};

use crate::helpers::spawn_app;

const COMMITTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json");

#[test]
fn the_committed_spec_is_the_generated_one() {
    let generated = bopah::api::openapi_text();
    if std::env::var_os("BOPAH_WRITE_OPENAPI").is_some() {
        std::fs::write(COMMITTED, generated).unwrap();
    }
    let committed = std::fs::read_to_string(COMMITTED).expect("openapi/openapi.json exists");
    assert!(
        committed == generated,
        "openapi/openapi.json is stale: run `BOPAH_WRITE_OPENAPI=1 cargo test --release --test service openapi`"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_documented_path_and_method_answers_with_a_documented_status() {
    let app = spawn_app().await;
    let served = app.get("/openapi.json").await;
    assert_eq!(served.status, 200);
    let spec: Value = served.json();
    assert_eq!(spec, serde_json::from_str::<Value>(bopah::api::openapi_text()).unwrap());

    // Real ids for the path parameters.
    let ds = app.upload_fixture("N10").await;
    let job = app.submit(&ds, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let done = app.wait_finished(&job).await;
    let policy = done["policy_id"].as_str().unwrap().to_string();

    let mut sent = 0;
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let concrete = path
                .replace("/v1/datasets/{id}", &format!("/v1/datasets/{ds}"))
                .replace("/v1/jobs/{id}", &format!("/v1/jobs/{job}"))
                .replace("/v1/policies/{id}", &format!("/v1/policies/{policy}"));
            let r = match (method.as_str(), path.as_str()) {
                ("post", "/v1/datasets") => {
                    app.upload(
                        "name=again&format=jsonl",
                        Some("application/x-ndjson"),
                        crate::helpers::jsonl(&crate::helpers::fixture_rows("N10")),
                    )
                    .await
                }
                ("post", "/v1/jobs") => app.submit(&ds, "basic-rl", json!({})).await,
                ("post", p) if p.ends_with("/act") => {
                    app.post_json(&concrete, &json!({"states": [0, 1], "mode": "greedy"}))
                        .await
                }
                ("post", _) => app.post_json(&concrete, &json!({})).await,
                ("get", _) => app.get(&concrete).await,
                // Delete last would remove the dataset other requests use: delete a fresh one.
                ("delete", _) => {
                    let other = app.upload_fixture("N10").await;
                    app.delete(&format!("/v1/datasets/{other}")).await
                }
                (m, _) => panic!("undocumented method {m}"),
            };
            let documented: Vec<u16> = op["responses"]
                .as_object()
                .unwrap()
                .keys()
                .map(|k| k.parse().unwrap())
                .collect();
            assert!(
                documented.contains(&r.status),
                "{method} {path}: {} not in {documented:?}: {}",
                r.status,
                r.text()
            );
            sent += 1;
        }
    }
    assert!(sent >= 13, "only {sent} operations documented");
    app.stop().await;
}

/// docs/api.md's table of error codes lists exactly `ErrorCode`'s codes, each once.
#[test]
fn the_documented_error_codes_are_the_enums() {
    use bopah::vocabulary::ErrorCode;
    let docs = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/api.md")).unwrap();
    let table = docs
        .split_once("| code | status | when |")
        .expect("docs/api.md has the table of error codes")
        .1;
    let documented: Vec<&str> = table
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .filter_map(|l| l.strip_prefix("| `")?.split_once("` |").map(|(code, _)| code))
        .collect();
    let mut sorted = documented.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(
        sorted.len(),
        documented.len(),
        "a code documented twice: {documented:?}"
    );
    let mut expected: Vec<&str> = ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
    expected.sort_unstable();
    let missing: Vec<_> = expected.iter().filter(|c| !sorted.contains(c)).collect();
    let extra: Vec<_> = sorted.iter().filter(|c| !expected.contains(c)).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "undocumented: {missing:?}; not codes: {extra:?}"
    );
}
