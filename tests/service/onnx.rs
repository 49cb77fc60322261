//! `GET /v1/policies/{id}/download?format=onnx`: the served policy as an ONNX model. The graphs' arithmetic is
//! checked by the exporter's own tests and by onnxruntime in the Python client's tests; here,
//! that the route serves the model of the right policy, with the table the download has.

use serde_json::json;

use super::helpers::*;
use bopah::data::onnx::{proto::DOUBLE, read_model};

#[tokio::test]
async fn a_tabular_policy_exports_its_table_and_a_missing_one_is_404() {
    let app = spawn_app().await;
    let ds = app.upload_fixture("N10").await;
    let job = app.submit(&ds, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let done = app.wait_finished(&job).await;
    let policy_id = done["policy_id"].as_str().expect("a policy").to_string();
    let view = app.get(&format!("/v1/policies/{policy_id}")).await.json();
    assert_eq!(view["onnx"], format!("/v1/policies/{policy_id}/download?format=onnx"));

    let reply = app.get(&format!("/v1/policies/{policy_id}/download?format=onnx")).await;
    assert_eq!(reply.status, 200);
    assert_eq!(reply.headers["content-type"], "application/onnx");
    let model = read_model(&reply.body).expect("an ONNX model");
    let meta = |k: &str| {
        model
            .metadata_props
            .iter()
            .find(|e| e.key == k)
            .map(|e| e.value.clone())
    };
    assert_eq!(meta("policy_id").as_deref(), Some(policy_id.as_str()));
    assert_eq!(meta("algorithm").as_deref(), Some("basic-rl"));
    let graph = model.graph.unwrap();
    let table = &graph.initializer.iter().find(|t| t.name == "pi").unwrap();
    assert_eq!((table.data_type, table.dims.clone()), (DOUBLE, vec![50, 4]));
    let file = app.get(&format!("/v1/policies/{policy_id}/download")).await.json();
    let expected: Vec<f64> = file["probabilities"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|p| p.as_f64().unwrap()))
        .collect();
    assert_eq!(
        table.double_data, expected,
        "the table is the policy file's, bit for bit"
    );

    let missing = app
        .get("/v1/policies/00000000-0000-4000-8000-000000000000/download?format=onnx")
        .await;
    assert_eq!((missing.status, missing.error_code()), (404, "not_found".into()));
    let bad = app
        .get(&format!("/v1/policies/{policy_id}/download?format=tflite"))
        .await;
    assert_eq!((bad.status, bad.error_code()), (400, "invalid_query".into()));
    assert_eq!(bad.json()["error"]["field"], "format");
    app.stop().await;
}
