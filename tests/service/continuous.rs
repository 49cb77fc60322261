//! Continuous datasets: the same episodes uploaded as JSON lines, CSV and NPZ give the same
//! dataset and summary; bad vectors and arrays are refused naming the field; tabular
//! algorithms and bad continuous params are refused (continuous_jobs.rs trains on them).

use bopah::data::npz::{write_npz, NpyArray};
use serde_json::{json, Value};

use crate::helpers::{jsonl, spawn_app_with};

/// 3 episodes of 4 steps, state in R^3, action in R^1; the last step of each is a timeout.
fn rows() -> Vec<Value> {
    let mut out = Vec::new();
    for e in 0..3 {
        for t in 0..4 {
            let x = (e * 4 + t) as f64;
            out.push(json!({
                "episode": e, "step": t,
                "state": [x * 0.5, -x, 1.0], "action": [0.1 * x - 0.5],
                "reward": -x, "next_state": [x * 0.5 + 0.5, -x - 1.0, 1.0],
                "terminal": false, "timeout": t == 3,
            }));
        }
    }
    out
}

fn csv_body() -> String {
    let mut s = String::from("episode,step,state_0,state_1,state_2,action_0,reward,next_state_0,next_state_1,next_state_2,terminal,timeout\n");
    for r in rows() {
        let v = |k: &str, i: usize| r[k][i].as_f64().unwrap();
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r["episode"],
            r["step"],
            v("state", 0),
            v("state", 1),
            v("state", 2),
            v("action", 0),
            r["reward"],
            v("next_state", 0),
            v("next_state", 1),
            v("next_state", 2),
            r["terminal"],
            r["timeout"]
        ));
    }
    s
}

fn npz_body(skip: Option<&str>, bad_rewards: bool) -> Vec<u8> {
    let rows = rows();
    let n = rows.len();
    let flat = |k: &str| {
        rows.iter()
            .flat_map(|r| {
                r[k].as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap() as f32)
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<f32>>()
    };
    let mut arrays = vec![
        (
            "observations",
            NpyArray::F32 {
                shape: vec![n, 3],
                data: flat("state"),
            },
        ),
        (
            "actions",
            NpyArray::F32 {
                shape: vec![n, 1],
                data: flat("action"),
            },
        ),
        (
            "rewards",
            NpyArray::F32 {
                shape: vec![if bad_rewards { n - 1 } else { n }],
                data: rows
                    .iter()
                    .take(if bad_rewards { n - 1 } else { n })
                    .map(|r| r["reward"].as_f64().unwrap() as f32)
                    .collect(),
            },
        ),
        (
            "next_observations",
            NpyArray::F32 {
                shape: vec![n, 3],
                data: flat("next_state"),
            },
        ),
        (
            "terminals",
            NpyArray::Bool {
                shape: vec![n],
                data: vec![false; n],
            },
        ),
        (
            "timeouts",
            NpyArray::Bool {
                shape: vec![n],
                data: rows.iter().map(|r| r["timeout"] == true).collect(),
            },
        ),
    ];
    arrays.retain(|(k, _)| Some(*k) != skip);
    let mut buf = std::io::Cursor::new(Vec::new());
    write_npz(&mut buf, &arrays).unwrap();
    buf.into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jsonl_csv_and_npz_uploads_of_the_same_episodes_agree() {
    let app = spawn_app_with(0, |_| {}).await;
    let a = app
        .upload("name=c&format=jsonl", Some("application/x-ndjson"), jsonl(&rows()))
        .await;
    let b = app.upload("name=c&format=csv", Some("text/csv"), csv_body()).await;
    let c = app
        .upload(
            "name=c&format=npz",
            Some("application/octet-stream"),
            npz_body(None, false),
        )
        .await;
    let mut summaries = Vec::new();
    for r in [&a, &b, &c] {
        assert_eq!(r.status, 201, "{}", r.text());
        let v = r.json();
        assert_eq!(
            (v["kind"].as_str(), v["episodes"].as_i64(), v["transitions"].as_i64()),
            (Some("continuous"), Some(3), Some(12))
        );
        assert_eq!(
            (v["observation_dim"].as_i64(), v["action_dim"].as_i64()),
            (Some(3), Some(1))
        );
        assert!(v["states"].is_null() && v["actions"].is_null());
        summaries.push(
            app.get(&format!("/v1/datasets/{}", v["id"].as_str().unwrap()))
                .await
                .json()["summary"]
                .clone(),
        );
    }
    // x = 0..12: state_0 = x / 2 has mean 2.75; returns are -(0+1+2+3), -(4+..+7), -(8+..+11).
    let s = &summaries[0];
    assert!((s["observations"]["mean"][0].as_f64().unwrap() - 2.75).abs() < 1e-6);
    assert_eq!(s["returns"]["min"].as_f64(), Some(-38.0));
    assert_eq!(
        (s["timeout_episodes"].as_u64(), s["open_episodes"].as_u64()),
        (Some(3), Some(0))
    );
    for other in &summaries[1..] {
        assert_eq!(other["returns"], s["returns"]);
        for k in ["mean", "std", "min", "max"] {
            for (x, y) in other["observations"][k]
                .as_array()
                .unwrap()
                .iter()
                .zip(s["observations"][k].as_array().unwrap())
            {
                assert!((x.as_f64().unwrap() - y.as_f64().unwrap()).abs() < 1e-5, "{k}");
            }
        }
    }
    // A tabular algorithm, or bad params: refused, nothing queued.
    let id = a.json()["id"].as_str().unwrap().to_string();
    let r = app.submit(&id, "basic-rl", json!({})).await;
    assert_eq!(
        (r.status, r.error_code().as_str()),
        (422, "unsupported_kind"),
        "{}",
        r.text()
    );
    let r = app.submit(&id, "ac-bopah", json!({"steps": 0})).await;
    assert_eq!((r.status, r.error_code().as_str()), (422, "invalid_params"));
    assert_eq!(app.stored().await.1, 0);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_continuous_uploads_name_the_field_and_store_nothing() {
    let app = spawn_app_with(0, |_| {}).await;
    let mut short = rows();
    short[5]["state"] = json!([1.0, 2.0]);
    let mut nan = jsonl(&rows());
    nan = nan.replacen("\"action\":[-0.5]", "\"action\":[NaN]", 1);
    let mut text_action = rows();
    text_action[2]["action"] = json!(["x"]);
    /// (case, query, content type, body, status, code, field)
    type Case<'a> = (&'a str, &'a str, &'a str, Vec<u8>, u16, &'a str, &'a str);
    let cases: Vec<Case> = vec![
        (
            "a shorter state",
            "name=c&format=jsonl",
            "application/x-ndjson",
            jsonl(&short).into_bytes(),
            422,
            "invalid_dataset",
            "state",
        ),
        (
            "NaN in an action",
            "name=c&format=jsonl",
            "application/x-ndjson",
            nan.into_bytes(),
            422,
            "invalid_dataset",
            "action[0]",
        ),
        (
            "a string in an action",
            "name=c&format=jsonl",
            "application/x-ndjson",
            jsonl(&text_action).into_bytes(),
            422,
            "invalid_dataset",
            "action[0]",
        ),
        (
            "states given for a continuous upload",
            "name=c&format=jsonl&states=4",
            "application/x-ndjson",
            jsonl(&rows()).into_bytes(),
            422,
            "invalid_dataset",
            "states",
        ),
        (
            "NPZ without rewards",
            "name=c&format=npz",
            "application/octet-stream",
            npz_body(Some("rewards"), false),
            422,
            "invalid_dataset",
            "rewards",
        ),
        (
            "NPZ rewards of the wrong length",
            "name=c&format=npz",
            "application/octet-stream",
            npz_body(None, true),
            422,
            "invalid_dataset",
            "rewards",
        ),
        (
            "NPZ that is not a zip",
            "name=c&format=npz",
            "application/octet-stream",
            b"not a zip".to_vec(),
            400,
            "malformed_body",
            "body",
        ),
        (
            "CSV without action columns",
            "name=c&format=csv",
            "text/csv",
            b"episode,state_0,reward,next_state_0,terminal\n0,1,1,1,true\n".to_vec(),
            422,
            "invalid_dataset",
            "action_0",
        ),
    ];
    for (name, query, ct, body, status, code, field) in cases {
        let r = app.upload(query, Some(ct), body).await;
        assert_eq!(
            (r.status, r.error_code().as_str()),
            (status, code),
            "{name}: {}",
            r.text()
        );
        assert_eq!(r.json()["error"]["field"], field, "{name}: {}", r.text());
        assert_eq!(app.stored().await, (0, 0, 0), "{name}: something was stored");
    }
    app.stop().await;
}

/// Files numpy wrote (`tests/fixtures/npz/`): a compressed one is stored whole, D4RL's raw
/// `get_dataset()` dump (no `next_observations`) is stored with its two rows that have no
/// next observation left out and counted in the summary, and a truncated archive is a 400 that
/// says so, storing nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn npz_files_numpy_wrote_are_stored_with_what_was_dropped_counted() {
    let app = spawn_app_with(0, |_| {}).await;
    let file =
        |name: &str| std::fs::read(format!("{}/tests/fixtures/npz/{name}.npz", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let r = app
        .upload(
            "name=d4rl&format=npz",
            Some("application/octet-stream"),
            file("compressed_float32"),
        )
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(
        (r.json()["transitions"].as_u64(), r.json()["episodes"].as_u64()),
        (Some(9), Some(3))
    );
    let id = r.json()["id"].as_str().unwrap().to_string();
    assert_eq!(
        app.get(&format!("/v1/datasets/{id}")).await.json()["summary"]["dropped_rows"],
        0
    );
    let r = app
        .upload(
            "name=raw&format=npz",
            Some("application/octet-stream"),
            file("get_dataset"),
        )
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(r.json()["transitions"].as_u64(), Some(7));
    let id = r.json()["id"].as_str().unwrap().to_string();
    assert_eq!(
        app.get(&format!("/v1/datasets/{id}")).await.json()["summary"]["dropped_rows"],
        2
    );
    let before = app.stored().await;
    let r = app
        .upload(
            "name=cut&format=npz",
            Some("application/octet-stream"),
            file("truncated"),
        )
        .await;
    assert_eq!(
        (r.status, r.error_code().as_str()),
        (400, "malformed_body"),
        "{}",
        r.text()
    );
    assert!(
        !r.json()["error"]["message"].as_str().unwrap().contains("missing"),
        "{}",
        r.text()
    );
    assert_eq!(app.stored().await, before, "nothing stored");
    app.stop().await;
}

/// `GET /v1/datasets/{id}/download` gives the upload back byte for byte, its SHA-256 (computed
/// here) as the ETag, a 304 to a client that has it, and a 404 for an unknown id.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_download_returns_the_upload_as_it_came() {
    use sha2::{Digest, Sha256};
    let app = spawn_app_with(0, |_| {}).await;
    let npz = std::fs::read(format!(
        "{}/tests/fixtures/npz/compressed_float32.npz",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let lines = jsonl(&rows());
    for (query, ct, body, media) in [
        (
            "name=n&format=npz",
            "application/octet-stream",
            npz,
            "application/x-npz",
        ),
        (
            "name=j&format=jsonl",
            "application/x-ndjson",
            lines.into_bytes(),
            "application/x-ndjson",
        ),
    ] {
        let r = app.upload(query, Some(ct), body.clone()).await;
        assert_eq!(r.status, 201, "{}", r.text());
        let id = r.json()["id"].as_str().unwrap().to_string();
        let d = app.get(&format!("/v1/datasets/{id}/download")).await;
        assert_eq!(d.status, 200);
        assert_eq!(d.body.as_ref(), body.as_slice(), "{query}: the bytes as uploaded");
        let sha: String = Sha256::digest(&body).iter().map(|b| format!("{b:02x}")).collect();
        let etag = d.headers["etag"].to_str().unwrap().to_string();
        assert_eq!(etag, format!("\"{sha}\""));
        assert_eq!(d.headers["content-type"], media);
        let req = axum::http::Request::get(format!("/v1/datasets/{id}/download"))
            .header("if-none-match", &etag)
            .body(axum::body::Body::empty())
            .unwrap();
        let (status, headers, _) = crate::helpers::oneshot(&app, req).await;
        assert_eq!(
            (status.as_u16(), headers["etag"].to_str().unwrap()),
            (304, etag.as_str())
        );
    }
    let missing = app
        .get(&format!("/v1/datasets/{}/download", uuid::Uuid::new_v4()))
        .await;
    assert_eq!((missing.status, missing.error_code().as_str()), (404, "not_found"));
    app.stop().await;
}
