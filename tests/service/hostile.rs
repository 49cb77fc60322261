//! Requests that must not take the server down or mean something they do not say: counts a
//! body merely declares (`?states=4294967295`, one row with a huge id, an array's shape) are
//! checked against the configured limits before anything is sized by them; the framework's own
//! refusals carry the error body; a row cannot give a field twice or a field the format does not
//! define; ids have one spelling. Each case asserts its status, code and field, and that
//! nothing was stored.

use axum::body::Body;
use axum::http::Request;
use bopah::data::npz::{write_npz, NpyArray};
use serde_json::json;

use crate::helpers::{oneshot, spawn_app_with, spawn_app_with_dir, TestApp};

const ND: Option<&str> = Some("application/x-ndjson");

fn row(state: u64, action: u64, next_state: u64, terminal: bool) -> String {
    format!(
        r#"{{"episode": 0, "state": {state}, "action": {action}, "reward": 0.5, "next_state": {next_state}, "terminal": {terminal}}}"#
    )
}

fn five_rows() -> String {
    (0..5).map(|t| row(t, t % 4, t + 1, t == 4) + "\n").collect()
}

/// Status, code, field (and row) of an error reply, and that nothing is stored.
async fn assert_refused(app: &TestApp, r: &bopah::http_client::Reply, status: u16, code: &str, field: &str) {
    assert_eq!(r.status, status, "{}", r.text());
    let e = &r.json()["error"];
    assert_eq!(e["code"], code, "{}", r.text());
    assert_eq!(e["field"], field, "{}", r.text());
    assert_eq!(app.stored().await, (0, 0, 0), "nothing stored after {code}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn declared_or_implied_counts_past_the_limits_are_refused_before_anything_is_sized() {
    let app = spawn_app_with(0, |_| {}).await;
    // Five rows that declare four billion states: before, the summary allocated per state.
    let r = app
        .upload("name=x&format=jsonl&states=4294967295&actions=4", ND, five_rows())
        .await;
    assert_refused(&app, &r, 422, "max_states_exceeded", "states").await;
    assert!(r.json()["error"]["message"].as_str().unwrap().contains("--max-states"));
    // One row whose id implies 4294967295 states (S inferred).
    let r = app
        .upload("name=x&format=jsonl", ND, row(4_294_967_294, 0, 0, true) + "\n")
        .await;
    assert_refused(&app, &r, 422, "max_states_exceeded", "state").await;
    assert_eq!(r.json()["error"]["row"], 1);
    let r = app
        .upload("name=x&format=jsonl", ND, row(0, 0, 4_294_967_294, true) + "\n")
        .await;
    assert_refused(&app, &r, 422, "max_states_exceeded", "next_state").await;
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_configured_limit_refuses_uploads_past_it_with_its_own_code() {
    let app = spawn_app_with(0, |c| {
        c.max_states = 100;
        c.max_actions = 10;
        c.max_state_action_pairs = 200;
        c.max_observation_dim = 4;
        c.max_action_dim = 2;
    })
    .await;
    let cases: Vec<(&str, &str, String, &str, &str)> = vec![
        (
            "an action id past --max-actions",
            "name=x&format=jsonl",
            format!("{}\n{}\n", row(0, 1, 1, false), row(1, 10, 2, true)),
            "max_actions_exceeded",
            "action",
        ),
        (
            "declared actions past --max-actions",
            "name=x&format=jsonl&actions=11",
            five_rows(),
            "max_actions_exceeded",
            "actions",
        ),
        (
            "declared S x A past --max-state-action-pairs",
            "name=x&format=jsonl&states=50&actions=5",
            five_rows(),
            "max_state_action_pairs_exceeded",
            "states",
        ),
        (
            "ids implying S x A = 50 x 5 past --max-state-action-pairs",
            "name=x&format=jsonl",
            format!("{}\n{}\n", row(3, 4, 1, false), row(49, 0, 2, true)),
            "max_state_action_pairs_exceeded",
            "state",
        ),
        (
            "a 5-vector state past --max-observation-dim",
            "name=x&format=jsonl",
            r#"{"episode": 0, "state": [1,2,3,4,5], "action": [0], "reward": 0, "next_state": [1,2,3,4,5], "terminal": true}"#.to_string() + "\n",
            "max_observation_dim_exceeded",
            "state",
        ),
        (
            "a 3-vector action past --max-action-dim",
            "name=x&format=jsonl",
            r#"{"episode": 0, "state": [1,2], "action": [0,0,0], "reward": 0, "next_state": [1,2], "terminal": true}"#.to_string() + "\n",
            "max_action_dim_exceeded",
            "action",
        ),
        (
            "CSV with five state columns",
            "name=x&format=csv",
            "episode,state_0,state_1,state_2,state_3,state_4,action_0,reward,next_state_0,next_state_1,next_state_2,next_state_3,next_state_4,terminal\n0,1,2,3,4,5,0,0,1,2,3,4,5,true\n".to_string(),
            "max_observation_dim_exceeded",
            "state_0",
        ),
    ];
    for (name, query, body, code, field) in cases {
        let ct = if query.contains("csv") { Some("text/csv") } else { ND };
        let r = app.upload(query, ct, body).await;
        assert_eq!(r.status, 422, "{name}: {}", r.text());
        assert_eq!(r.json()["error"]["code"], code, "{name}: {}", r.text());
        assert_eq!(r.json()["error"]["field"], field, "{name}: {}", r.text());
        assert_eq!(app.stored().await, (0, 0, 0), "{name}: nothing stored");
    }
    // An NPZ whose arrays are 5 wide.
    let n = 3;
    let f32s = |w: usize| NpyArray::F32 {
        shape: vec![n, w],
        data: vec![0.5; n * w],
    };
    let flags = |v: bool| NpyArray::Bool {
        shape: vec![n],
        data: vec![v; n],
    };
    let mut buf = std::io::Cursor::new(Vec::new());
    write_npz(
        &mut buf,
        &[
            ("observations", f32s(5)),
            ("actions", f32s(1)),
            (
                "rewards",
                NpyArray::F32 {
                    shape: vec![n],
                    data: vec![0.0; n],
                },
            ),
            ("next_observations", f32s(5)),
            ("terminals", flags(false)),
            ("timeouts", flags(true)),
        ],
    )
    .unwrap();
    let r = app
        .upload("name=x&format=npz", Some("application/x-npz"), buf.into_inner())
        .await;
    assert_refused(&app, &r, 422, "max_observation_dim_exceeded", "observations").await;
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_npz_whose_shape_overflows_is_refused_as_what_it_is() {
    let app = spawn_app_with(0, |_| {}).await;
    // A header claiming 2^40 x 2^40 float32s over 12 bytes of data.
    let mut header = "{'descr': '<f4', 'fortran_order': False, 'shape': (1099511627776, 1099511627776), }".to_string();
    while !(10 + header.len() + 1).is_multiple_of(64) {
        header.push(' ');
    }
    header.push('\n');
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend((header.len() as u16).to_le_bytes());
    npy.extend(header.as_bytes());
    npy.extend([0u8; 12]);
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        use std::io::Write;
        let mut zip = zip::ZipWriter::new(&mut buf);
        let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
        zip.start_file("observations.npy", opts).unwrap();
        zip.write_all(&npy).unwrap();
        zip.finish().unwrap();
    }
    let r = app
        .upload("name=x&format=npz", Some("application/x-npz"), buf.into_inner())
        .await;
    assert_refused(&app, &r, 422, "invalid_dataset", "observations").await;
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_on_a_dataset_past_a_since_lowered_limit_is_refused_at_submission() {
    let app = spawn_app_with(0, |_| {}).await;
    let id = app.upload_fixture("N100").await;
    let parts = app.stop_keeping_dir().await;
    let app = spawn_app_with_dir(parts, 0, |c| c.max_states = 10).await;
    let r = app.submit(&id, "bopah", json!({})).await;
    assert_eq!(r.status, 422, "{}", r.text());
    assert_eq!(r.json()["error"]["code"], "max_states_exceeded");
    assert_eq!(r.json()["error"]["field"], "dataset_id");
    assert_eq!(app.get("/v1/jobs").await.json()["total"], 0, "no job queued");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_frameworks_own_refusals_carry_the_error_body() {
    let app = spawn_app_with(0, |_| {}).await;
    let get = |uri: &str| Request::get(uri).body(Body::empty()).unwrap();
    let (status, _, body) = oneshot(&app, get("/v1/nothing-here")).await;
    assert_eq!(
        (status.as_u16(), body["error"]["code"].as_str()),
        (404, Some("unknown_route"))
    );
    let (status, headers, body) = oneshot(&app, Request::delete("/v1/jobs").body(Body::empty()).unwrap()).await;
    assert_eq!(
        (status.as_u16(), body["error"]["code"].as_str()),
        (405, Some("method_not_allowed"))
    );
    assert!(headers.get("allow").is_some(), "405 keeps Allow: {headers:?}");
    let long = format!("/v1/datasets?name={}", "a".repeat(9000));
    let (status, _, body) = oneshot(&app, get(&long)).await;
    assert_eq!(
        (status.as_u16(), body["error"]["code"].as_str()),
        (414, Some("uri_too_long"))
    );
    let mut many = Request::get("/healthz");
    for i in 0..70 {
        many = many.header(format!("x-h{i}"), "1");
    }
    let (status, _, body) = oneshot(&app, many.body(Body::empty()).unwrap()).await;
    assert_eq!(
        (status.as_u16(), body["error"]["code"].as_str()),
        (431, Some("headers_too_large"))
    );
    let big = Request::get("/healthz")
        .header("x-big", "b".repeat(40_000))
        .body(Body::empty())
        .unwrap();
    let (status, _, body) = oneshot(&app, big).await;
    assert_eq!(
        (status.as_u16(), body["error"]["code"].as_str()),
        (431, Some("headers_too_large"))
    );
    // The same over TCP, through hyper: an unknown route and a long URI.
    let r = app.client.get("/v1/nothing-here").await.unwrap();
    assert_eq!((r.status, r.error_code().as_str()), (404, "unknown_route"));
    let r = app.client.get(&long).await.unwrap();
    assert_eq!((r.status, r.error_code().as_str()), (414, "uri_too_long"));
    // Ordinary requests are untouched.
    let (status, _, body) = oneshot(&app, get("/healthz")).await;
    assert_eq!(status.as_u16(), 200, "{body}");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_row_may_not_repeat_a_field_or_give_one_the_format_does_not_define() {
    let app = spawn_app_with(0, |_| {}).await;
    let good = row(0, 1, 1, false);
    let cases = [
        (
            "JSONL: a key twice (the last would win)",
            "name=x&format=jsonl",
            format!("{good}\n{}\n", r#"{"episode": 0, "state": 1, "state": 99999, "action": 0, "reward": 0, "next_state": 2, "terminal": true}"#),
            "state",
            Some(2),
        ),
        (
            "JSONL: a misspelt optional field",
            "name=x&format=jsonl",
            format!("{good}\n{}\n", r#"{"episode": 0, "state": 1, "action": 0, "reward": 0, "next_state": 2, "terminal": true, "timeuot": true}"#),
            "timeuot",
            Some(2),
        ),
        (
            "JSONL continuous: an unknown field",
            "name=x&format=jsonl",
            r#"{"episode": 0, "state": [1], "action": [0], "reward": 0, "next_state": [1], "terminal": true, "info": 3}"#.to_string() + "\n",
            "info",
            Some(1),
        ),
        (
            "CSV: an unknown column (a pandas index)",
            "name=x&format=csv",
            ",episode,state,action,reward,next_state,terminal\n0,0,0,1,0.5,1,true\n".to_string(),
            "",
            None,
        ),
        (
            "CSV: a column twice",
            "name=x&format=csv",
            "episode,state,action,reward,next_state,terminal,state\n0,0,1,0.5,1,true,3\n".to_string(),
            "state",
            None,
        ),
        (
            "CSV continuous: a vector column past a gap",
            "name=x&format=csv",
            "episode,state_0,state_2,action_0,reward,next_state_0,terminal\n0,1,2,0,0,1,true\n".to_string(),
            "state_2",
            None,
        ),
    ];
    for (name, query, body, field, row) in cases {
        let ct = if query.contains("csv") { Some("text/csv") } else { ND };
        let r = app.upload(query, ct, body).await;
        assert_eq!(r.status, 422, "{name}: {}", r.text());
        let e = &r.json()["error"];
        assert_eq!(e["code"], "invalid_dataset", "{name}: {}", r.text());
        assert_eq!(e["field"], field, "{name}: {}", r.text());
        assert_eq!(e["row"].as_u64().map(|r| r as usize), row, "{name}: {}", r.text());
        assert_eq!(app.stored().await, (0, 0, 0), "{name}: nothing stored");
    }
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_jsonl_upload_may_start_with_a_byte_order_mark_as_a_csv_one_may() {
    let app = spawn_app_with(0, |_| {}).await;
    let rows = five_rows();
    let plain = app.upload("name=plain&format=jsonl", ND, rows.clone()).await;
    let marked = app.upload("name=bom&format=jsonl", ND, format!("\u{feff}{rows}")).await;
    assert_eq!((plain.status, marked.status), (201, 201), "{}", marked.text());
    let id = |r: &bopah::http_client::Reply| r.json()["id"].as_str().unwrap().to_string();
    let a = app.get(&format!("/v1/datasets/{}", id(&plain))).await.json();
    let b = app.get(&format!("/v1/datasets/{}", id(&marked))).await.json();
    assert_eq!(a["summary"], b["summary"]);
    assert_eq!(
        (a["states"].clone(), a["transitions"].clone()),
        (b["states"].clone(), b["transitions"].clone())
    );
    assert_ne!(a["sha256"], b["sha256"], "the stored file is the upload as it came");
    let csv = "\u{feff}episode,state,action,reward,next_state,terminal\n0,0,1,0.5,1,true\n";
    assert_eq!(app.upload("name=c&format=csv", Some("text/csv"), csv).await.status, 201);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ids_are_taken_only_as_the_api_writes_them() {
    let app = spawn_app_with(0, |_| {}).await;
    let id = app.upload_fixture("N10").await;
    assert_eq!(app.get(&format!("/v1/datasets/{id}")).await.status, 200);
    let simple = id.replace('-', "");
    for other in [id.to_uppercase(), format!("{{{id}}}"), simple, format!("urn:uuid:{id}")] {
        let r = app.get(&format!("/v1/datasets/{other}")).await;
        assert_eq!((r.status, r.error_code().as_str()), (400, "invalid_id"), "{other}");
        let r = app.get(&format!("/v1/jobs?dataset_id={other}")).await;
        assert_eq!((r.status, r.error_code().as_str()), (400, "invalid_id"), "{other}");
        let r = app.submit(&other, "bopah", json!({})).await;
        assert_eq!(r.status, 422, "{other}: {}", r.text());
        assert_eq!(r.json()["error"]["field"], "dataset_id");
    }
    assert_eq!(app.get("/v1/jobs").await.json()["total"], 0);
    app.stop().await;
}

/// CORS is off unless origins are configured: then a preflight from a listed origin is answered
/// with it, a request from another origin gets no allow header, and a default server sends none.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cors_answers_only_the_configured_origins() {
    let preflight = |origin: &str| {
        Request::builder()
            .method("OPTIONS")
            .uri("/v1/jobs")
            .header("origin", origin)
            .header("access-control-request-method", "POST")
            .header("access-control-request-headers", "content-type")
            .body(Body::empty())
            .unwrap()
    };
    let get = |origin: &str| {
        Request::get("/v1/jobs")
            .header("origin", origin)
            .body(Body::empty())
            .unwrap()
    };
    let allowed = |h: &axum::http::HeaderMap| {
        h.get("access-control-allow-origin")
            .map(|v| v.to_str().unwrap().to_string())
    };
    let app = spawn_app_with(0, |c| c.cors_origins = vec!["https://app.example:8443".into()]).await;
    let (status, headers, _) = oneshot(&app, preflight("https://app.example:8443")).await;
    assert!(status.is_success(), "{status}");
    assert_eq!(allowed(&headers).as_deref(), Some("https://app.example:8443"));
    let methods = headers["access-control-allow-methods"].to_str().unwrap().to_string();
    assert!(methods.contains("POST") && methods.contains("DELETE"), "{methods}");
    let (status, headers, _) = oneshot(&app, get("https://app.example:8443")).await;
    assert_eq!(
        (status.as_u16(), allowed(&headers).as_deref()),
        (200, Some("https://app.example:8443"))
    );
    assert!(headers["access-control-expose-headers"]
        .to_str()
        .unwrap()
        .contains("etag"));
    let (_, headers, _) = oneshot(&app, get("https://evil.example")).await;
    assert_eq!(allowed(&headers), None, "another origin is not allowed");
    app.stop().await;
    let plain = spawn_app_with(0, |_| {}).await;
    let (_, headers, _) = oneshot(&plain, get("https://app.example:8443")).await;
    assert_eq!(allowed(&headers), None, "no CORS by default");
    let (status, _, _) = oneshot(&plain, preflight("https://app.example:8443")).await;
    assert_eq!(status.as_u16(), 405, "no preflight answered by default");
    plain.stop().await;
}
