//! What the documentation promises, checked against the server: the README's walk-through runs
//! as written (its rows, its curl bodies, the answers it shows), every request body shown in
//! docs/api.md and every request example of the OpenAPI document is accepted, and every error
//! code in docs/api.md's table is produced by some request (or, for the codes a job stores, by
//! the event the table names).

use std::collections::BTreeSet;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Method, Request};
use bopah::vocabulary::ErrorCode;
use serde_json::{json, Value};

use crate::helpers::{fixture_rows, jsonl, oneshot, pendulum_rows, spawn_app_with, TestApp};

fn doc(path: &str) -> String {
    std::fs::read_to_string(format!("{}/{path}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

/// One `curl` command of a shell block: method, target (after the host), content type, body.
#[derive(Debug, Clone)]
struct Curl {
    method: Method,
    target: String,
    content_type: Option<String>,
    body: Option<String>,
}

/// Every `curl` command in the file's shell blocks, continuation lines joined, with the shell
/// quoting of `'...'"$VAR"'...'` undone: `'$NAME'` becomes `{NAME}`.
fn curls(text: &str) -> Vec<Curl> {
    let mut joined = Vec::new();
    let mut current = String::new();
    for line in text.lines() {
        let line = line.trim_start();
        if current.is_empty() && !line.starts_with("curl ") {
            continue;
        }
        let (part, more) = match line.split_once(" #") {
            Some((p, _)) if !p.trim_end().ends_with('\\') => (p.trim_end(), false),
            _ => match line.strip_suffix('\\') {
                Some(p) => (p.trim_end(), true),
                None => (line, false),
            },
        };
        current.push_str(part);
        current.push(' ');
        if !more {
            joined.push(std::mem::take(&mut current));
        }
    }
    joined
        .into_iter()
        .map(|c| {
            let c = unquote_variables(&c);
            let quoted = |flag: &str| {
                c.split_once(flag).map(|(_, rest)| {
                    let rest = rest.trim_start().trim_start_matches('\'');
                    rest.split_once('\'').map_or(rest, |(v, _)| v).to_string()
                })
            };
            let target = c.split_once("localhost:8080").unwrap().1;
            let target = target.split(['\'', ' ']).next().unwrap().to_string();
            let method = if c.contains("-X POST") {
                Method::POST
            } else if c.contains("-X DELETE") {
                Method::DELETE
            } else {
                Method::GET
            };
            let content_type = quoted("-H 'content-type:").map(|t| t.trim().to_string());
            let body = quoted(" -d ");
            Curl {
                method,
                target,
                content_type,
                body,
            }
        })
        .collect()
}

/// `'$NAME'` (a shell variable spliced between single-quoted parts) as `{NAME}`.
fn unquote_variables(command: &str) -> String {
    let mut out = String::new();
    let mut rest = command;
    while let Some(i) = rest.find("'$") {
        let name: String = rest[i + 2..].chars().take_while(|c| c.is_ascii_uppercase()).collect();
        let after = &rest[i + 2 + name.len()..];
        match after.strip_prefix('\'') {
            Some(tail) if !name.is_empty() => {
                out.push_str(&rest[..i]);
                out.push_str(&format!("{{{name}}}"));
                rest = tail;
            }
            _ => {
                out.push_str(&rest[..i + 2]);
                rest = &rest[i + 2..];
            }
        }
    }
    out.push_str(rest);
    out
}

fn fill(text: &str, names: &[(&str, &str)]) -> String {
    names.iter().fold(text.to_string(), |t, (name, value)| {
        t.replace(&format!("{{{name}}}"), value).replace(name, value)
    })
}

async fn send(app: &TestApp, c: &Curl, names: &[(&str, &str)]) -> bopah::http_client::Reply {
    let target = fill(&c.target, names);
    let body = c.body.as_deref().map(|b| fill(b, names)).unwrap_or_default();
    app.send(c.method.clone(), &target, c.content_type.as_deref(), body)
        .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_walk_through_runs_as_written() {
    let readme = doc("README.md");
    let rows = readme
        .split_once("cat > log.jsonl <<'ROWS'\n")
        .and_then(|(_, r)| r.split_once("\nROWS"))
        .expect("the README writes log.jsonl")
        .0
        .to_string();
    let commands = curls(&readme);
    let find = |m: Method, part: &str| {
        commands
            .iter()
            .find(|c| c.method == m && c.target.contains(part))
            .unwrap_or_else(|| panic!("the README has {m} {part}"))
            .clone()
    };
    let app = spawn_app_with(0, |_| {}).await;

    // 1. Upload: the answer shows what it says.
    let upload = find(Method::POST, "/v1/datasets");
    let r = app
        .send(
            Method::POST,
            &upload.target,
            upload.content_type.as_deref(),
            rows + "\n",
        )
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    let shown = readme
        .split_once("# -> 201 ")
        .unwrap()
        .1
        .lines()
        .next()
        .unwrap()
        .replace(", ...}", "}");
    let shown: Value = serde_json::from_str(&shown).unwrap();
    let dataset = r.json();
    for (k, v) in shown.as_object().unwrap() {
        if k != "id" {
            assert_eq!(&dataset[k], v, "the README shows {k} = {v}");
        }
    }
    let dataset_id = dataset["id"].as_str().unwrap().to_string();

    // 2. Train.
    let submit = find(Method::POST, "/v1/jobs");
    let r = send(&app, &submit, &[("DATASET", &dataset_id)]).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = r.json()["id"].as_str().unwrap().to_string();
    assert_eq!(app.run_pending_jobs().await, vec![job.clone()]);

    // 3. Watch, 4. read what it learned.
    let polled = send(&app, &find(Method::GET, "/v1/jobs/JOB"), &[("JOB", &job)])
        .await
        .json();
    assert_eq!(polled["status"], "succeeded", "{polled}");
    let result = send(&app, &find(Method::GET, "/v1/jobs/JOB/result"), &[("JOB", &job)])
        .await
        .json();
    assert_eq!(result["alpha"]["parameterisation"], "per-state", "{result}");
    assert_eq!(result["alpha"]["values"].as_array().unwrap().len(), 3);
    let policy = result["policy_id"].as_str().unwrap().to_string();

    // 5. Act and download.
    let act = find(Method::POST, "/act");
    let r = send(&app, &act, &[("POLICY", &policy)]).await;
    assert_eq!(r.status, 200, "{}", r.text());
    let asked = serde_json::from_str::<Value>(act.body.as_deref().unwrap()).unwrap()["states"]
        .as_array()
        .unwrap()
        .len();
    assert_eq!(r.json()["probabilities"].as_array().unwrap().len(), asked);
    let file = send(&app, &find(Method::GET, "/download"), &[("POLICY", &policy)]).await;
    assert_eq!(
        (file.status, file.json()["format"].as_str()),
        (200, Some("bopah.tabular-policy"))
    );
    app.stop().await;
}

/// A continuous dataset and a trained (BC) policy on it, for the continuous examples.
async fn continuous_policy(app: &TestApp) -> (String, String) {
    let r = app
        .upload(
            "name=pendulum&format=jsonl",
            Some("application/x-ndjson"),
            jsonl(&pendulum_rows(300, 3, 5)),
        )
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    let dataset = r.json()["id"].as_str().unwrap().to_string();
    let r = app
        .submit(&dataset, "bc", json!({"steps": 20, "batch_size": 16, "hidden": 8}))
        .await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = r.json()["id"].as_str().unwrap().to_string();
    app.run_pending_jobs().await;
    let done = app.get(&format!("/v1/jobs/{job}")).await.json();
    assert_eq!(done["status"], "succeeded", "{done}");
    (dataset, done["policy_id"].as_str().unwrap().to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_request_body_in_the_api_docs_and_the_openapi_examples_is_accepted() {
    let app = spawn_app_with(0, |_| {}).await;
    // docs/api.md's tabular examples use S = 50 and A = 4, as the fixture's data does.
    let tabular = app.upload_fixture("N10").await;
    let job = app.submit(&tabular, "bopah", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    app.run_pending_jobs().await;
    let tabular_policy = app.get(&format!("/v1/jobs/{job}")).await.json()["policy_id"]
        .as_str()
        .unwrap()
        .to_string();
    let (pendulum, continuous_policy) = continuous_policy(&app).await;

    let api = doc("docs/api.md");
    let mut checked = 0;
    for c in curls(&api).iter().filter(|c| c.body.is_some()) {
        let body: Value = serde_json::from_str(&fill(
            c.body.as_deref().unwrap(),
            &[("DATASET", &tabular), ("PENDULUM", &pendulum)],
        ))
        .unwrap_or_else(|e| panic!("{c:?}: the documented body is not JSON: {e}"));
        let policy = if body.get("observations").is_some() {
            &continuous_policy
        } else {
            &tabular_policy
        };
        let r = send(
            &app,
            c,
            &[("DATASET", &tabular), ("PENDULUM", &pendulum), ("$POLICY", policy)],
        )
        .await;
        assert!(matches!(r.status, 200 | 202), "{c:?}: {} {}", r.status, r.text());
        checked += 1;
    }
    assert!(checked >= 4, "only {checked} documented bodies found");

    // The request examples of the OpenAPI document.
    let spec: Value = serde_json::from_str(bopah::api::openapi_text()).unwrap();
    let schemas = &spec["components"]["schemas"];
    let example = |name: &str| schemas[name]["example"].clone();
    let mut job_example = example("JobRequest");
    job_example["dataset_id"] = json!(tabular);
    let r = app.post_json("/v1/jobs", &job_example).await;
    assert_eq!(r.status, 202, "{}", r.text());
    for (name, policy) in [
        ("ActRequest", &tabular_policy),
        ("ContinuousActRequest", &continuous_policy),
    ] {
        let body = example(name);
        assert!(body.is_object(), "{name} has an example");
        let r = app.post_json(&format!("/v1/policies/{policy}/act"), &body).await;
        assert_eq!(r.status, 200, "{name}: {}", r.text());
    }
    app.stop().await;
}

/// docs/api.md's table of error codes.
fn documented_codes() -> BTreeSet<String> {
    doc("docs/api.md")
        .split_once("| code | status | when |")
        .unwrap()
        .1
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .filter_map(|l| Some(l.strip_prefix("| `")?.split_once('`')?.0.to_string()))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_documented_error_code_can_be_produced() {
    let mut seen: BTreeSet<String> = BTreeSet::new();
    let mut saw = |code: &str, what: &str| {
        assert!(!code.is_empty(), "{what}: no code");
        seen.insert(code.to_string());
    };
    let app = spawn_app_with(0, |c| {
        c.max_upload_bytes = 1_000_000;
        c.max_observation_dim = 5;
        c.max_action_dim = 2;
    })
    .await;
    let nd = Some("application/x-ndjson");
    let raw = |method: Method, uri: &str| Request::builder().method(method).uri(uri).body(Body::empty()).unwrap();
    let code_of = |body: &Value| body["error"]["code"].as_str().unwrap_or("").to_string();

    // The framework's own refusals.
    let (_, _, b) = oneshot(&app, raw(Method::GET, "/v1/jobs/%FF")).await;
    saw(&code_of(&b), "a path that is not UTF-8");
    let (_, _, b) = oneshot(&app, raw(Method::GET, "/v2/nothing")).await;
    saw(&code_of(&b), "unknown route");
    let (_, _, b) = oneshot(&app, raw(Method::DELETE, "/v1/jobs")).await;
    saw(&code_of(&b), "method not allowed");
    let (_, _, b) = oneshot(&app, raw(Method::GET, &format!("/v1/jobs?x={}", "a".repeat(9000)))).await;
    saw(&code_of(&b), "uri too long");
    let mut many = Request::get("/healthz");
    for i in 0..70 {
        many = many.header(format!("x-h{i}"), "1");
    }
    let (_, _, b) = oneshot(&app, many.body(Body::empty()).unwrap()).await;
    saw(&code_of(&b), "headers too large");

    // Queries, ids, bodies.
    saw(&app.get("/v1/jobs?limit=0").await.error_code(), "bad query");
    saw(&app.get("/v1/jobs/not-a-uuid").await.error_code(), "bad id");
    saw(
        &app.get(&format!("/v1/jobs/{}", uuid::Uuid::new_v4()))
            .await
            .error_code(),
        "no such job",
    );
    let post = |path: &str, ct: Option<&'static str>, body: String| {
        let (app, path) = (&app, path.to_string());
        async move { app.send(Method::POST, &path, ct, body).await }
    };
    saw(
        &post("/v1/jobs", Some("application/json"), "{".into())
            .await
            .error_code(),
        "malformed",
    );
    saw(
        &post("/v1/jobs", Some("text/plain"), "{}".into()).await.error_code(),
        "media type",
    );
    saw(
        &app.upload("name=big&format=jsonl", nd, "x".repeat(1_100_000))
            .await
            .error_code(),
        "too large",
    );
    saw(
        &app.upload("name=bad&format=jsonl", nd, "{\"episode\": 0}\n")
            .await
            .error_code(),
        "a bad row",
    );
    saw(
        &app.upload("name=empty&format=jsonl", nd, "").await.error_code(),
        "empty",
    );
    saw(
        &app.upload(
            "name=many&format=jsonl&states=4294967295",
            nd,
            jsonl(&fixture_rows("N10")),
        )
        .await
        .error_code(),
        "states past the limit",
    );
    saw(
        &app.upload(
            "name=many&format=jsonl&actions=4294967295",
            nd,
            jsonl(&fixture_rows("N10")),
        )
        .await
        .error_code(),
        "actions past the limit",
    );
    saw(
        &app.upload(
            "name=many&format=jsonl&states=100000&actions=100",
            nd,
            jsonl(&fixture_rows("N10")),
        )
        .await
        .error_code(),
        "pairs past the limit",
    );
    let vector_row = |obs: usize, act: usize| {
        json!({"episode": 0, "state": vec![0.5; obs], "action": vec![0.1; act], "reward": 1.0,
               "next_state": vec![0.5; obs], "terminal": true})
    };
    saw(
        &app.upload("name=wide&format=jsonl", nd, jsonl(&[vector_row(6, 1)]))
            .await
            .error_code(),
        "observation dim past the limit",
    );
    saw(
        &app.upload("name=wide&format=jsonl", nd, jsonl(&[vector_row(3, 3)]))
            .await
            .error_code(),
        "action dim past the limit",
    );

    // Jobs and policies.
    let tabular = app.upload_fixture("N10").await;
    let (pendulum, continuous_policy) = continuous_policy(&app).await;
    let submit = |dataset: &str, algorithm: &str, params: Value| {
        let body = json!({"dataset_id": dataset, "algorithm": algorithm, "params": params});
        let app = &app;
        async move { app.post_json("/v1/jobs", &body).await }
    };
    saw(
        &submit(&tabular, "dqn", json!({})).await.error_code(),
        "unknown algorithm",
    );
    saw(
        &submit(&tabular, "ac-bopah", json!({})).await.error_code(),
        "continuous on tabular",
    );
    saw(
        &submit(&pendulum, "bopah", json!({})).await.error_code(),
        "tabular on continuous",
    );
    saw(
        &submit(&tabular, "ramdp", json!({"kappa": -1})).await.error_code(),
        "bad params",
    );
    saw(
        &post(
            "/v1/jobs",
            Some("application/json"),
            json!({"dataset_id": tabular}).to_string(),
        )
        .await
        .error_code(),
        "missing algorithm",
    );
    let queued = submit(&tabular, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    saw(
        &app.get(&format!("/v1/jobs/{queued}/result")).await.error_code(),
        "no result yet",
    );
    saw(
        &app.delete(&format!("/v1/datasets/{tabular}")).await.error_code(),
        "dataset in use",
    );
    saw(
        &app.delete(&format!("/v1/jobs/{queued}")).await.error_code(),
        "delete a queued job",
    );
    let keyed = |key: &str, seed: u64| {
        let body = json!({"dataset_id": tabular, "algorithm": "basic-rl", "seed": seed}).to_string();
        let req = Request::post("/v1/jobs")
            .header("content-type", "application/json")
            .header("idempotency-key", key)
            .body(Body::from(body))
            .unwrap();
        let app = &app;
        async move { app.request(req).await }
    };
    assert_eq!(keyed("k", 1).await.status, 202);
    saw(&keyed("k", 2).await.error_code(), "an idempotency key reused");
    saw(&keyed("no spaces", 2).await.error_code(), "a malformed header");
    app.run_pending_jobs().await;
    saw(
        &post(&format!("/v1/jobs/{queued}/cancel"), None, String::new())
            .await
            .error_code(),
        "cancel a finished job",
    );
    let policy = app.get(&format!("/v1/jobs/{queued}")).await.json()["policy_id"]
        .as_str()
        .unwrap()
        .to_string();
    saw(
        &app.post_json(&format!("/v1/policies/{policy}/act"), &json!({"states": [99]}))
            .await
            .error_code(),
        "state out of range",
    );
    saw(
        &app.post_json(
            &format!("/v1/policies/{continuous_policy}/act"),
            &json!({"observations": [[1.0, 2.0]]}),
        )
        .await
        .error_code(),
        "observation of the wrong length",
    );

    // The codes a job stores: canceled while queued; its dataset file gone when it runs; killed
    // during each of its attempts; and an internal failure (a policy file gone from disk).
    let job_code = |id: String| {
        let app = &app;
        async move {
            app.get(&format!("/v1/jobs/{id}")).await.json()["error"]["code"]
                .as_str()
                .unwrap_or("")
                .to_string()
        }
    };
    let canceled = submit(&tabular, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    post(&format!("/v1/jobs/{canceled}/cancel"), None, String::new()).await;
    saw(&job_code(canceled).await, "canceled");
    let orphan_data = app.upload_fixture("N10").await;
    let orphan = submit(&orphan_data, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let file: String = sqlx::query_scalar("SELECT path FROM datasets WHERE id = $1")
        .bind(&orphan_data)
        .fetch_one(&app.pool())
        .await
        .unwrap();
    std::fs::remove_file(app.dir.path().join(file)).unwrap();
    app.run_pending_jobs().await;
    saw(&job_code(orphan).await, "dataset file gone");
    let killed = submit(&tabular, "basic-rl", json!({})).await.json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let claimed = bopah::store::jobs::claim_next(&app.pool(), app.backend(), "test:1", Duration::from_secs(30))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(claimed.id, killed);
    bopah::store::jobs::recover_interrupted(&app.pool(), 1, None)
        .await
        .unwrap();
    saw(&job_code(killed).await, "killed during every attempt");
    let path: String = sqlx::query_scalar("SELECT path FROM policies WHERE id = $1")
        .bind(&policy)
        .fetch_one(&app.pool())
        .await
        .unwrap();
    std::fs::remove_file(app.dir.path().join(path)).unwrap();
    saw(
        &app.get(&format!("/v1/policies/{policy}/download")).await.error_code(),
        "policy file gone",
    );

    // Last: the server is stopping.
    app.queue().begin_shutdown();
    saw(
        &submit(&tabular, "basic-rl", json!({})).await.error_code(),
        "shutting down",
    );
    app.stop().await;

    // The codes of `--auth keys` and the tenant quotas.
    let one_episode = jsonl(&pendulum_rows(200, 1, 5));
    let keyed = spawn_app_with(0, |c| {
        c.auth = bopah::config::AuthMode::Keys;
        c.tenant_max_datasets = Some(1);
        c.tenant_max_bytes = Some(one_episode.len() as u64);
        c.tenant_max_active_jobs = Some(1);
        c.tenant_max_steps = Some(10);
        c.upload_rate = Some(2);
    })
    .await;
    let quota_code = |r: bopah::http_client::Reply| r.error_code();
    let member = keyed.make_key("acme", bopah::auth::Role::Member).await;
    let upload = |body: String, key: String| {
        let keyed = &keyed;
        async move {
            keyed
                .send_as(Some(&key), Method::POST, "/v1/datasets?name=q&format=jsonl", nd, body)
                .await
        }
    };
    let first = upload(one_episode.clone(), member.key.clone()).await;
    assert_eq!(first.status, 201, "{}", first.text());
    let dataset = first.json()["id"].as_str().unwrap().to_string();
    saw(
        &quota_code(upload(one_episode.clone(), member.key.clone()).await),
        "a second dataset",
    );
    saw(
        &quota_code(upload(one_episode.clone(), member.key.clone()).await),
        "a third upload in a minute",
    );
    let other = keyed.make_key("beta", bopah::auth::Role::Member).await;
    saw(
        &quota_code(upload(jsonl(&pendulum_rows(200, 2, 5)), other.key.clone()).await),
        "too many bytes",
    );
    let submit = |steps: u64| {
        let (keyed, key, dataset) = (&keyed, member.key.clone(), dataset.clone());
        async move {
            let body = json!({"dataset_id": dataset, "algorithm": "bc", "params": {"steps": steps}}).to_string();
            keyed
                .send_as(Some(&key), Method::POST, "/v1/jobs", Some("application/json"), body)
                .await
        }
    };
    saw(&quota_code(submit(11).await), "too many steps");
    assert_eq!(submit(10).await.status, 202);
    saw(&quota_code(submit(10).await), "a second active job");
    let reader = keyed.make_key("acme", bopah::auth::Role::Reader).await;
    let revoked = keyed.make_key("acme", bopah::auth::Role::Member).await;
    bopah::store::api_keys::revoke(&keyed.pool(), &revoked.id)
        .await
        .unwrap();
    for (key, what) in [
        (None, "no key"),
        (Some("Basic x".to_string()), "not a bearer key"),
        (
            Some(format!("Bearer {}", bopah::auth::NewKey::generate().key)),
            "a key never made",
        ),
        (Some(format!("Bearer {}", revoked.key)), "a revoked key"),
        (Some(format!("Bearer {}", reader.key)), "a reader deletes"),
    ] {
        let mut req = Request::builder()
            .method(Method::DELETE)
            .uri(format!("/v1/datasets/{}", uuid::Uuid::new_v4()));
        if let Some(k) = key {
            req = req.header("authorization", k);
        }
        let r = keyed.request(req.body(Body::empty()).unwrap()).await;
        saw(&r.error_code(), what);
    }
    keyed.stop().await;

    let documented = documented_codes();
    let every: BTreeSet<String> = ErrorCode::ALL.iter().map(|c| c.as_str().to_string()).collect();
    assert_eq!(documented, every, "docs/api.md's table is the enum");
    let never: Vec<_> = documented.difference(&seen).collect();
    assert!(never.is_empty(), "documented but never produced: {never:?}");
}
