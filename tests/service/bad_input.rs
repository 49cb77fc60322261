//! Bad input: each case asserts the status, the error code (and field where there is one) and
//! that nothing was stored: no dataset, no job, no file left in the data directory.

use serde_json::json;

use crate::helpers::{jsonl, spawn_app_with};

const ROW: &str =
    r#"{"episode": 0, "step": 0, "state": 0, "action": 1, "reward": 0.5, "next_state": 1, "terminal": false}"#;

fn with_row(extra: &str) -> String {
    format!("{ROW}\n{extra}\n")
}

struct Upload {
    name: &'static str,
    query: &'static str,
    content_type: Option<&'static str>,
    body: String,
    status: u16,
    code: &'static str,
    field: Option<&'static str>,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_uploads_are_refused_with_a_named_field_and_store_nothing() {
    let app = spawn_app_with(0, |c| c.max_upload_bytes = 4096).await;
    let q = "name=bad&format=jsonl";
    let nd = Some("application/x-ndjson");
    let big: String = (0..100).map(|t| format!(
        r#"{{"episode": 0, "step": {t}, "state": 0, "action": 0, "reward": 0, "next_state": 0, "terminal": false}}"#
    ) + "\n").collect();
    let cases = vec![
        Upload {
            name: "malformed JSON line",
            query: q,
            content_type: nd,
            body: with_row("{\"episode\": 0,"),
            status: 400,
            code: "malformed_body",
            field: Some("row"),
        },
        Upload {
            name: "NaN reward",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": 0, "step": 1, "state": 1, "action": 0, "reward": NaN, "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("reward"),
        },
        Upload {
            name: "reward as a string",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": 0, "step": 1, "state": 1, "action": 0, "reward": "1", "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("reward"),
        },
        Upload {
            name: "missing next_state",
            query: q,
            content_type: nd,
            body: with_row(r#"{"episode": 0, "step": 1, "state": 1, "action": 0, "reward": 1, "terminal": true}"#),
            status: 422,
            code: "invalid_dataset",
            field: Some("next_state"),
        },
        Upload {
            name: "state out of declared range",
            query: "name=bad&format=jsonl&states=5",
            content_type: nd,
            body: with_row(
                r#"{"episode": 0, "step": 1, "state": 7, "action": 0, "reward": 1, "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("state"),
        },
        Upload {
            name: "action out of declared range",
            query: "name=bad&format=jsonl&actions=2",
            content_type: nd,
            body: with_row(
                r#"{"episode": 0, "step": 1, "state": 1, "action": 2, "reward": 1, "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("action"),
        },
        Upload {
            name: "negative step",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": 1, "step": -1, "state": 1, "action": 0, "reward": 1, "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("step"),
        },
        Upload {
            name: "step not increasing",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": 0, "step": 0, "state": 1, "action": 0, "reward": 1, "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("step"),
        },
        Upload {
            name: "row after the terminal row",
            query: q,
            content_type: nd,
            body: format!(
                "{}\n{}\n",
                ROW.replace("false", "true"),
                ROW.replace("\"step\": 0", "\"step\": 1")
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("episode"),
        },
        Upload {
            name: "terminal not a boolean",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": 0, "step": 1, "state": 1, "action": 0, "reward": 1, "next_state": 2, "terminal": "yes"}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("terminal"),
        },
        Upload {
            name: "episode a boolean",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": true, "step": 1, "state": 1, "action": 0, "reward": 1, "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("episode"),
        },
        Upload {
            name: "behaviour_prob above 1",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": 0, "step": 1, "state": 1, "action": 0, "reward": 1, "next_state": 2, "terminal": true, "behaviour_prob": 1.5}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("behaviour_prob"),
        },
        Upload {
            name: "a row that is not an object",
            query: q,
            content_type: nd,
            body: with_row("[1, 2, 3]"),
            status: 422,
            code: "invalid_dataset",
            field: Some("row"),
        },
        Upload {
            name: "a vector state after tabular rows",
            query: q,
            content_type: nd,
            body: with_row(
                r#"{"episode": 1, "state": [0.1, 0.2], "action": 0, "reward": 1, "next_state": 2, "terminal": true}"#,
            ),
            status: 422,
            code: "invalid_dataset",
            field: Some("state"),
        },
        Upload {
            name: "empty body",
            query: q,
            content_type: nd,
            body: String::new(),
            status: 422,
            code: "empty_dataset",
            field: Some("body"),
        },
        Upload {
            name: "only blank lines",
            query: q,
            content_type: nd,
            body: "\n\n  \n".into(),
            status: 422,
            code: "empty_dataset",
            field: Some("body"),
        },
        Upload {
            name: "oversized body",
            query: q,
            content_type: nd,
            body: big,
            status: 413,
            code: "payload_too_large",
            field: Some("body"),
        },
        Upload {
            name: "wrong content type",
            query: q,
            content_type: Some("image/png"),
            body: with_row(""),
            status: 415,
            code: "unsupported_media_type",
            field: Some("content-type"),
        },
        Upload {
            name: "form content type for CSV",
            query: "name=bad&format=csv",
            content_type: Some("application/x-www-form-urlencoded"),
            body: "a,b\n".into(),
            status: 415,
            code: "unsupported_media_type",
            field: Some("content-type"),
        },
        Upload {
            name: "missing name",
            query: "format=jsonl",
            content_type: nd,
            body: with_row(""),
            status: 400,
            code: "invalid_query",
            field: Some("name"),
        },
        Upload {
            name: "unknown format",
            query: "name=bad&format=xml",
            content_type: nd,
            body: with_row(""),
            status: 400,
            code: "invalid_query",
            field: Some("format"),
        },
        Upload {
            name: "zero states",
            query: "name=bad&format=jsonl&states=0",
            content_type: nd,
            body: with_row(""),
            status: 400,
            code: "invalid_query",
            field: Some("states"),
        },
        Upload {
            name: "unknown query parameter",
            query: "name=bad&format=jsonl&gamma=0.9",
            content_type: nd,
            body: with_row(""),
            status: 400,
            code: "invalid_query",
            field: Some("gamma"),
        },
        Upload {
            name: "CSV without a required column",
            query: "name=bad&format=csv",
            content_type: Some("text/csv"),
            body: "episode,state,action,reward,terminal\n0,0,0,1,true\n".into(),
            status: 422,
            code: "invalid_dataset",
            field: Some("next_state"),
        },
        Upload {
            name: "CSV record with too many fields",
            query: "name=bad&format=csv",
            content_type: Some("text/csv"),
            body: "episode,state,action,reward,next_state,terminal\n0,0,0,1,1,true,9\n".into(),
            status: 400,
            code: "malformed_body",
            field: Some("row"),
        },
        Upload {
            name: "CSV infinite reward",
            query: "name=bad&format=csv",
            content_type: Some("text/csv"),
            body: "episode,state,action,reward,next_state,terminal\n0,0,0,inf,1,true\n".into(),
            status: 422,
            code: "invalid_dataset",
            field: Some("reward"),
        },
    ];
    assert!(cases.len() >= 25);
    for c in cases {
        let r = app.upload(c.query, c.content_type, c.body).await;
        let e = &r.json()["error"];
        assert_eq!(r.status, c.status, "{}: {}", c.name, r.text());
        assert_eq!(e["code"], c.code, "{}: {}", c.name, r.text());
        if let Some(f) = c.field {
            assert_eq!(e["field"], f, "{}: {}", c.name, r.text());
        }
        assert!(!e["message"].as_str().unwrap_or("").is_empty(), "{}", c.name);
        assert_eq!(app.stored().await, (0, 0, 0), "{}: something was stored", c.name);
    }
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_job_requests_are_refused_and_queue_nothing() {
    let app = spawn_app_with(0, |_| {}).await;
    let rows: Vec<serde_json::Value> = (0..4)
        .map(|e| json!({"episode": e, "state": e % 3, "action": 0, "reward": 1.0, "next_state": (e + 1) % 3, "terminal": true}))
        .collect();
    let r = app
        .upload("name=ok&format=jsonl", Some("application/x-ndjson"), jsonl(&rows))
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    let ds = r.json()["id"].as_str().unwrap().to_string();
    let post = |ct: Option<&'static str>, body: String| app.send(hyper::http::Method::POST, "/v1/jobs", ct, body);
    let json_ct = Some("application/json");
    /// (case, content type, body, status, code, field)
    type Case<'a> = (&'a str, Option<&'static str>, String, u16, &'a str, Option<&'a str>);
    let cases: Vec<Case> = vec![
        (
            "unknown dataset id",
            json_ct,
            json!({"dataset_id": uuid::Uuid::new_v4().to_string(), "algorithm": "bopah"}).to_string(),
            404,
            "not_found",
            Some("dataset_id"),
        ),
        (
            "dataset id not a uuid",
            json_ct,
            json!({"dataset_id": "abc", "algorithm": "bopah"}).to_string(),
            422,
            "invalid_request",
            Some("dataset_id"),
        ),
        (
            "missing algorithm",
            json_ct,
            json!({"dataset_id": ds}).to_string(),
            422,
            "invalid_request",
            Some("algorithm"),
        ),
        (
            "unknown algorithm",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "dqn"}).to_string(),
            422,
            "unknown_algorithm",
            Some("algorithm"),
        ),
        (
            "continuous algorithm",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "ac-bopah"}).to_string(),
            422,
            "unsupported_algorithm",
            Some("algorithm"),
        ),
        (
            "negative kappa",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "ramdp", "params": {"kappa": -1}}).to_string(),
            422,
            "invalid_params",
            Some("params.kappa"),
        ),
        (
            "a parameter of another algorithm",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "basic-rl", "params": {"n_wedge": 5}}).to_string(),
            422,
            "invalid_params",
            Some("params.n_wedge"),
        ),
        (
            "dof above S",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "bopah", "params": {"dof": 99}}).to_string(),
            422,
            "invalid_params",
            Some("params.dof"),
        ),
        (
            "behaviour table of the wrong shape",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "spibb", "params": {"behaviour_policy": [[1.0]]}}).to_string(),
            422,
            "invalid_params",
            Some("params.behaviour_policy"),
        ),
        (
            "negative seed",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "bopah", "seed": -3}).to_string(),
            422,
            "invalid_request",
            Some("seed"),
        ),
        (
            "unknown field",
            json_ct,
            json!({"dataset_id": ds, "algorithm": "bopah", "priority": 1}).to_string(),
            422,
            "invalid_request",
            Some("priority"),
        ),
        (
            "malformed JSON",
            json_ct,
            "{\"dataset_id\": ".into(),
            400,
            "malformed_body",
            Some("body"),
        ),
        (
            "empty body",
            json_ct,
            String::new(),
            400,
            "malformed_body",
            Some("body"),
        ),
        (
            "not an object",
            json_ct,
            "[1]".into(),
            422,
            "invalid_request",
            Some("body"),
        ),
        (
            "wrong content type",
            Some("text/plain"),
            json!({"dataset_id": ds, "algorithm": "bopah"}).to_string(),
            415,
            "unsupported_media_type",
            Some("content-type"),
        ),
    ];
    for (name, ct, body, status, code, field) in cases {
        let r = post(ct, body).await;
        assert_eq!(
            (r.status, r.error_code().as_str()),
            (status, code),
            "{name}: {}",
            r.text()
        );
        if let Some(f) = field {
            assert_eq!(r.json()["error"]["field"], f, "{name}");
        }
        assert_eq!(app.stored().await.1, 0, "{name}: a job was stored");
    }
    // Ids and filters.
    for (path, status, code) in [
        ("/v1/jobs/not-a-uuid", 400, "invalid_id"),
        (&*format!("/v1/jobs/{}", uuid::Uuid::new_v4()), 404, "not_found"),
        (&*format!("/v1/datasets/{}", uuid::Uuid::new_v4()), 404, "not_found"),
        (&*format!("/v1/policies/{}", uuid::Uuid::new_v4()), 404, "not_found"),
        ("/v1/jobs?status=done", 400, "invalid_query"),
        ("/v1/jobs?limit=0", 400, "invalid_query"),
    ] {
        let r = app.get(path).await;
        assert_eq!(
            (r.status, r.error_code().as_str()),
            (status, code),
            "{path}: {}",
            r.text()
        );
    }
    app.stop().await;
}
