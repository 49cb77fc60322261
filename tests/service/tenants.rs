//! Tenants and API keys end to end (`--auth keys`): docs/api.md's access table, read from the
//! document, checked cell by cell for three tenants (their own member, admin and reader keys,
//! another tenant's member key, no key, a key never made, a revoked key), with no request ever
//! reading or changing another tenant's resources; the CLI's keys against a real server; and
//! `serve` refusing to run keyless on a non-loopback address.

use std::collections::BTreeMap;

use axum::http::Method;
use bopah::auth::{NewKey, Role};
use serde_json::{json, Value};

use bopah::http_client::Reply;

use crate::helpers::{fixture_rows, jsonl, spawn_app_with_keys, TestApp};

/// The access table: operation -> column -> expected status (`None`: "-", not applicable).
fn access_table() -> Vec<(String, BTreeMap<String, Option<u16>>)> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/api.md")).unwrap();
    let (_, rest) = doc
        .split_once("| operation | member |")
        .expect("docs/api.md has the access table");
    let mut lines = rest.lines();
    let header: Vec<String> = std::iter::once("member")
        .chain(
            lines
                .next()
                .unwrap()
                .split('|')
                .map(str::trim)
                .filter(|c| !c.is_empty()),
        )
        .map(String::from)
        .collect();
    lines.next(); // | --- |
    lines
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).filter(|c| !c.is_empty()).collect();
            let op = cells[0].trim_matches('`').to_string();
            let expected = header
                .iter()
                .zip(&cells[1..])
                .map(|(h, c)| (h.clone(), c.parse::<u16>().ok()))
                .collect();
            (op, expected)
        })
        .collect()
}

/// One tenant's keys and resources.
struct Tenant {
    name: String,
    member: NewKey,
    admin: NewKey,
    reader: NewKey,
    revoked: NewKey,
    dataset: String,
    job: String,
    policy: String,
}

async fn call(app: &TestApp, key: Option<&str>, op: &str, t: &Tenant) -> Reply {
    let (method, path) = op.split_once(' ').unwrap();
    let path = path
        .replace("{dataset}", &t.dataset)
        .replace("{job}", &t.job)
        .replace("{policy}", &t.policy);
    let method: Method = method.parse().unwrap();
    let (content_type, body) = match (method.as_str(), path.as_str()) {
        ("POST", "/v1/datasets") => (Some("application/x-ndjson"), jsonl(&fixture_rows("N100")[..40])),
        ("POST", "/v1/jobs") => (
            Some("application/json"),
            json!({"dataset_id": t.dataset, "algorithm": "basic-rl", "seed": 1}).to_string(),
        ),
        ("POST", p) if p.ends_with("/act") => (Some("application/json"), json!({"states": [0, 1]}).to_string()),
        _ => (None, String::new()),
    };
    let path = if path == "/v1/datasets" && method == Method::POST {
        "/v1/datasets?name=upload&format=jsonl&states=50&actions=4".to_string()
    } else {
        path
    };
    app.send_as(key, method, &path, content_type, body).await
}

/// Every id a list answer names.
fn listed(r: &Reply) -> Vec<String> {
    let v = r.json();
    ["datasets", "jobs", "policies"]
        .iter()
        .filter_map(|k| v[k].as_array())
        .flatten()
        .filter_map(|x| x["id"].as_str().map(String::from))
        .collect()
}

async fn tenant(app: &TestApp, name: &str) -> Tenant {
    let member = app.make_key(name, Role::Member).await;
    let t = Tenant {
        name: name.into(),
        admin: app.make_key(name, Role::Admin).await,
        reader: app.make_key(name, Role::Reader).await,
        revoked: app.make_key(name, Role::Member).await,
        dataset: String::new(),
        job: String::new(),
        policy: String::new(),
        member,
    };
    let r = call(app, Some(&t.member.key), "POST /v1/datasets", &t).await;
    assert_eq!(r.status, 201, "{}", r.text());
    let dataset = r.json()["id"].as_str().unwrap().to_string();
    let t = Tenant { dataset, ..t };
    let r = call(app, Some(&t.member.key), "POST /v1/jobs", &t).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = r.json()["id"].as_str().unwrap().to_string();
    Tenant { job, ..t }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_access_table_holds_for_three_tenants_and_no_tenant_sees_anothers_resources() {
    let app = spawn_app_with_keys().await;
    let mut tenants = Vec::new();
    for name in ["acme", "beta", "gamma"] {
        tenants.push(tenant(&app, name).await);
    }
    app.run_pending_jobs().await;
    for t in &mut tenants {
        let job = app
            .send_as(
                Some(&t.member.key),
                Method::GET,
                &format!("/v1/jobs/{}", t.job),
                None,
                "",
            )
            .await;
        assert_eq!(job.json()["status"], "succeeded", "{}", job.text());
        t.policy = job.json()["policy_id"].as_str().unwrap().to_string();
        let revoked = bopah::store::api_keys::revoke(&app.pool(), &t.revoked.id)
            .await
            .unwrap();
        assert!(revoked.unwrap().revoked_at.is_some());
    }
    let never_made = NewKey::generate();
    let table = access_table();
    assert!(table.len() >= 20, "the table has its rows");
    let (reads, deletes): (Vec<_>, Vec<_>) = table.iter().partition(|(op, _)| !op.starts_with("DELETE"));
    let mut cells = 0;
    let mut cross_tenant_successes = Vec::new();
    for pass in [reads, deletes] {
        // The jobs the read pass submitted end before anything is deleted.
        app.run_pending_jobs().await;
        for (i, owner) in tenants.iter().enumerate() {
            let other = &tenants[(i + 1) % tenants.len()];
            // Everything the owner has, and what the other tenant has: a list must show the
            // former and none of the latter.
            let theirs = [&other.dataset, &other.job, &other.policy];
            for (op, expected) in &pass {
                // The deleting member goes last, after every column that must not delete.
                let mut columns: Vec<(&String, &Option<u16>)> = expected.iter().collect();
                columns.sort_by_key(|(c, _)| c.as_str() == "member");
                for (column, want) in columns {
                    let Some(want) = *want else { continue };
                    let key = match column.as_str() {
                        "member" => Some(owner.member.key.as_str()),
                        "admin" => Some(owner.admin.key.as_str()),
                        "reader" => Some(owner.reader.key.as_str()),
                        "other tenant's" => Some(other.member.key.as_str()),
                        "no key" => None,
                        "bad key" => Some(never_made.key.as_str()),
                        "revoked key" => Some(owner.revoked.key.as_str()),
                        c => panic!("unknown column {c}"),
                    };
                    let r = call(&app, key, op, owner).await;
                    cells += 1;
                    assert_eq!(r.status, want, "{op} as {column} of {}: {}", owner.name, r.text());
                    if column == "other tenant's" && (200..300).contains(&r.status) {
                        let ids = listed(&r);
                        if [&owner.dataset, &owner.job, &owner.policy]
                            .iter()
                            .any(|id| ids.contains(id))
                        {
                            cross_tenant_successes.push(format!("{op} by {} listed {}'s", other.name, owner.name));
                        }
                    }
                    if r.status == 401 {
                        let code = r.json()["error"]["code"].as_str().unwrap().to_string();
                        let want_code = match column.as_str() {
                            "no key" => "missing_api_key",
                            "revoked key" => "revoked_api_key",
                            _ => "invalid_api_key",
                        };
                        assert_eq!(code, want_code, "{op} as {column}");
                        assert_eq!(r.headers["www-authenticate"], "Bearer realm=\"bopah\"");
                    }
                    if r.status == 403 {
                        assert_eq!(r.json()["error"]["code"], "forbidden");
                    }
                    if op.starts_with("GET /v1/") && !op.contains('{') && (200..300).contains(&r.status) {
                        let ids = listed(&r);
                        assert!(
                            theirs.iter().all(|id| !ids.contains(id)) || column == "other tenant's",
                            "{op} as {column} of {} lists {}'s resources",
                            owner.name,
                            other.name
                        );
                    }
                }
            }
            if pass.iter().any(|(op, _)| op.starts_with("DELETE")) {
                // Only the owner's member deleted: the tenants whose turn is still to come have
                // all their resources.
                for later in &tenants[i + 1..] {
                    for path in [
                        format!("/v1/datasets/{}", later.dataset),
                        format!("/v1/jobs/{}", later.job),
                    ] {
                        let r = app.send_as(Some(&later.member.key), Method::GET, &path, None, "").await;
                        assert_eq!(
                            r.status, 200,
                            "{}'s {path} survived {}'s deletes",
                            later.name, owner.name
                        );
                    }
                }
            }
        }
    }
    assert!(cells > 3 * 100, "{cells} cells");
    assert!(cross_tenant_successes.is_empty(), "{cross_tenant_successes:?}");
    // Every tenant's own data was deleted by its member in the last pass, and nothing else.
    let rows: Vec<(String, i64)> =
        sqlx::query_as("SELECT tenant, COUNT(*) FROM datasets GROUP BY tenant ORDER BY tenant")
            .fetch_all(&app.pool())
            .await
            .unwrap();
    // Each tenant keeps the datasets its member and admin uploaded in the read pass.
    assert_eq!(
        rows,
        vec![("acme".into(), 2), ("beta".into(), 2), ("gamma".into(), 2)],
        "datasets per tenant"
    );
    let stray: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM jobs j JOIN datasets d ON d.id = j.dataset_id WHERE d.tenant != j.tenant",
    )
    .fetch_one(&app.pool())
    .await
    .unwrap();
    assert_eq!(stray, 0, "no job of one tenant on another's dataset");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idempotency_keys_are_per_tenant() {
    let app = spawn_app_with_keys().await;
    let (a, b) = (
        app.make_key("acme", Role::Member).await,
        app.make_key("beta", Role::Member).await,
    );
    let upload = |key: String| {
        let app = &app;
        async move {
            let mut req = axum::http::Request::builder()
                .method(Method::POST)
                .uri("/v1/datasets?name=same&format=jsonl&states=50&actions=4")
                .header("content-type", "application/x-ndjson")
                .header("idempotency-key", "retry-1")
                .header("authorization", format!("Bearer {key}"));
            req = req.header("x-test", "1");
            app.request(
                req.body(axum::body::Body::from(jsonl(&fixture_rows("N100")[..40])))
                    .unwrap(),
            )
            .await
        }
    };
    let (first_a, first_b) = (upload(a.key.clone()).await, upload(b.key.clone()).await);
    assert_eq!((first_a.status, first_b.status), (201, 201));
    let (id_a, id_b): (Value, Value) = (first_a.json()["id"].clone(), first_b.json()["id"].clone());
    assert_ne!(id_a, id_b, "the same key in two tenants makes two datasets");
    let again = upload(a.key.clone()).await;
    assert_eq!(
        (again.status, again.json()["id"].clone()),
        (201, id_a),
        "a replay within the tenant"
    );
    assert_eq!(again.headers["idempotent-replayed"], "true");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_keys_commands_work_beside_a_running_server_and_serve_refuses_keyless_non_loopback() {
    let bin = env!("CARGO_BIN_EXE_bopah");
    // The commands run on the data directory of a server that is up and holds its lock.
    let app = spawn_app_with_keys().await;
    let dir = app.dir.path().to_path_buf();
    let run = operator_command(&app);
    let (code, out, err) = run(&["keys", "create", "--tenant", "acme", "--role", "reader"]);
    assert_eq!(code, Some(0), "{err}");
    let made: Value = serde_json::from_str(&out).unwrap();
    let key = made["key"].as_str().unwrap();
    assert!(bopah::auth::parse_key(key).is_ok(), "{key}");
    assert_eq!(
        (made["tenant"].as_str(), made["role"].as_str()),
        (Some("acme"), Some("reader"))
    );
    let ok = app.send_as(Some(key), Method::GET, "/v1/datasets", None, "").await;
    assert_eq!(ok.status, 200, "the running server takes the new key: {}", ok.text());
    let upload = app
        .send_as(
            Some(key),
            Method::POST,
            "/v1/datasets?name=x",
            Some("application/x-ndjson"),
            "",
        )
        .await;
    assert_eq!(
        (upload.status, upload.json()["error"]["code"].as_str()),
        (403, Some("forbidden"))
    );
    let (_, out, _) = run(&["keys", "list"]);
    let listed: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(listed["keys"].as_array().unwrap().len(), 1);
    assert!(!out.contains(&key[22..]), "the secret is never listed");
    let secret_file = std::fs::read_to_string(dir.join("auth.secret")).unwrap();
    assert!(!out.contains(secret_file.trim()));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("auth.secret")).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    let (code, _, err) = run(&["keys", "create", "--tenant", "Not A Name"]);
    assert_eq!(code, Some(2), "a bad tenant name is a usage error: {err}");
    let (code, _, err) = run(&["keys", "revoke", "0123456789abcdef"]);
    assert_eq!(code, Some(2), "{err}");
    let (code, out, _) = run(&["keys", "revoke", made["id"].as_str().unwrap()]);
    assert_eq!(code, Some(0));
    let revoked: Value = serde_json::from_str(&out).unwrap();
    assert!(revoked["revoked"]["revoked_at"].is_string());
    let refused = app.send_as(Some(key), Method::GET, "/v1/datasets", None, "").await;
    assert_eq!(
        (refused.status, refused.json()["error"]["code"].as_str()),
        (401, Some("revoked_api_key"))
    );
    app.stop().await;
    // Keyless on every interface: refused before it serves anything.
    let out = std::process::Command::new(bin)
        .args(["serve", "--listen", "0.0.0.0:0", "--data-dir"])
        .arg(tempfile::tempdir().unwrap().path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing to serve without API keys"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn quotas_refuse_past_their_limit_per_tenant_and_store_nothing() {
    let small = jsonl(&fixture_rows("N100")[..10]);
    let large = jsonl(&fixture_rows("N100")[..40]);
    let (s, b) = (small.len() as u64, large.len() as u64);
    assert!(3 * s < 2 * b);
    let app = crate::helpers::spawn_app_with(0, |c| {
        c.auth = bopah::config::AuthMode::Keys;
        c.tenant_max_datasets = Some(3);
        c.tenant_max_bytes = Some(2 * b + b / 2);
        c.tenant_max_active_jobs = Some(1);
        c.tenant_max_steps = Some(1000);
    })
    .await;
    let (acme, beta) = (
        app.make_key("acme", Role::Member).await,
        app.make_key("beta", Role::Member).await,
    );
    let files = || std::fs::read_dir(app.dir.path().join("datasets")).unwrap().count();
    // Bytes: two large uploads fit in 2.5 of them, a third does not.
    assert_eq!(upload(&app, &acme, &large).await.status, 201);
    assert_eq!(upload(&app, &acme, &large).await.status, 201);
    let r = upload(&app, &acme, &large).await;
    assert_eq!(
        (r.status, r.error_code()),
        (413, "quota_bytes_exceeded".to_string()),
        "{}",
        r.text()
    );
    assert_eq!(files(), 2, "the refused upload's file is gone");
    // Datasets: three small uploads of another tenant, then the fourth is refused; acme's
    // quota is its own.
    for _ in 0..3 {
        assert_eq!(upload(&app, &beta, &small).await.status, 201);
    }
    let r = upload(&app, &beta, &small).await;
    assert_eq!((r.status, r.error_code()), (429, "quota_datasets_exceeded".to_string()));
    assert_eq!(files(), 5);
    let listed = app
        .send_as(Some(&beta.key), Method::GET, "/v1/datasets", None, "")
        .await;
    assert_eq!(listed.json()["total"], 3);
    // Active jobs: one queued; a second is refused until the first ends.
    let dataset = listed.json()["datasets"][0]["id"].as_str().unwrap().to_string();
    let submit = |params: Value| {
        app.send_as(
            Some(&beta.key),
            Method::POST,
            "/v1/jobs",
            Some("application/json"),
            json!({"dataset_id": dataset, "algorithm": "basic-rl", "params": params}).to_string(),
        )
    };
    assert_eq!(submit(json!({})).await.status, 202);
    let r = submit(json!({})).await;
    assert_eq!(
        (r.status, r.error_code()),
        (429, "quota_active_jobs_exceeded".to_string())
    );
    let jobs: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM jobs")
        .fetch_one(&app.pool())
        .await
        .unwrap();
    assert_eq!(jobs, 1, "the refused job is not stored");
    app.run_pending_jobs().await;
    assert_eq!(submit(json!({})).await.status, 202, "room again once the first ended");
    app.run_pending_jobs().await;
    app.stop().await;

    // Steps per job: a continuous job past the quota.
    let app = crate::helpers::spawn_app_with(0, |c| {
        c.auth = bopah::config::AuthMode::Keys;
        c.tenant_max_steps = Some(1000);
    })
    .await;
    let acme = app.make_key("acme", Role::Member).await;
    let continuous = upload_pendulum(&app, &acme).await;
    let job = |steps: u64| bc_job(&app, &acme, &continuous, steps);
    let r = job(5000).await;
    assert_eq!((r.status, r.error_code()), (429, "quota_steps_exceeded".to_string()));
    assert_eq!(r.json()["error"]["field"], "params.steps");
    assert_eq!(job(1000).await.status, 202);
    app.stop().await;
}

/// A small continuous (Pendulum) dataset of `key`'s tenant; its id.
async fn upload_pendulum(app: &TestApp, key: &NewKey) -> String {
    let r = app
        .send_as(
            Some(&key.key),
            Method::POST,
            "/v1/datasets?name=p&format=jsonl",
            Some("application/x-ndjson"),
            jsonl(&crate::helpers::pendulum_rows(200, 2, 5)),
        )
        .await;
    assert_eq!(r.status, 201, "{}", r.text());
    r.json()["id"].as_str().unwrap().to_string()
}

/// A BC job of `steps` steps on `dataset`.
async fn bc_job(app: &TestApp, key: &NewKey, dataset: &str, steps: u64) -> Reply {
    let body = json!({"dataset_id": dataset, "algorithm": "bc", "params": {"steps": steps}});
    app.send_as(
        Some(&key.key),
        Method::POST,
        "/v1/jobs",
        Some("application/json"),
        body.to_string(),
    )
    .await
}

/// An operator command (`bopah keys ...`, `bopah tenants ...`) on `app`'s store, beside the
/// running server: its exit code, stdout and stderr.
fn operator_command(app: &TestApp) -> impl Fn(&[&str]) -> (Option<i32>, String, String) {
    let dir = app.dir.path().display().to_string();
    let store_args: Vec<String> = match &app.database_url {
        Some(url) => vec!["--database-url".into(), url.clone(), "--payload-dir".into(), dir],
        None => vec!["--data-dir".into(), dir],
    };
    move |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_bopah"))
            .args(args)
            .args(&store_args)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    }
}

async fn upload(app: &TestApp, key: &NewKey, body: &str) -> Reply {
    app.send_as(
        Some(&key.key),
        Method::POST,
        "/v1/datasets?name=q&format=jsonl&states=50&actions=4",
        Some("application/x-ndjson"),
        body.to_string(),
    )
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn act_and_uploads_are_rate_limited_per_key() {
    let app = crate::helpers::spawn_app_with(0, |c| {
        c.auth = bopah::config::AuthMode::Keys;
        c.act_rate = Some(3);
        c.upload_rate = Some(2);
    })
    .await;
    let (one, two) = (
        app.make_key("acme", Role::Member).await,
        app.make_key("acme", Role::Member).await,
    );
    let small = jsonl(&fixture_rows("N100")[..10]);
    assert_eq!(upload(&app, &one, &small).await.status, 201);
    assert_eq!(upload(&app, &one, &small).await.status, 201);
    let r = upload(&app, &one, &small).await;
    assert_eq!(
        (r.status, r.error_code()),
        (429, "rate_limited".to_string()),
        "{}",
        r.text()
    );
    let wait: u64 = r.headers["retry-after"].to_str().unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait), "retry after {wait} s");
    let listed = app.send_as(Some(&one.key), Method::GET, "/v1/datasets", None, "").await;
    assert_eq!(
        (listed.status, listed.json()["total"].as_i64()),
        (200, Some(2)),
        "reads are not limited; nothing stored"
    );
    // Another key of the same tenant has its own bucket.
    let r = upload(&app, &two, &small).await;
    assert_eq!(r.status, 201);
    let dataset = r.json()["id"].as_str().unwrap().to_string();
    let job = app
        .send_as(
            Some(&two.key),
            Method::POST,
            "/v1/jobs",
            Some("application/json"),
            json!({"dataset_id": dataset, "algorithm": "basic-rl"}).to_string(),
        )
        .await;
    assert_eq!(job.status, 202);
    app.run_pending_jobs().await;
    let job_id = job.json()["id"].as_str().unwrap().to_string();
    let policy = app
        .send_as(Some(&two.key), Method::GET, &format!("/v1/jobs/{job_id}"), None, "")
        .await
        .json()["policy_id"]
        .as_str()
        .unwrap()
        .to_string();
    let act = |key: &NewKey| {
        let (path, key) = (format!("/v1/policies/{policy}/act"), key.key.clone());
        let app = &app;
        async move {
            app.send_as(
                Some(&key),
                Method::POST,
                &path,
                Some("application/json"),
                json!({"states": [0]}).to_string(),
            )
            .await
        }
    };
    let statuses: Vec<u16> = {
        let mut s = Vec::new();
        for _ in 0..4 {
            s.push(act(&one).await.status);
        }
        s
    };
    assert_eq!(statuses, vec![200, 200, 200, 429], "3 per second, then refused");
    assert_eq!(act(&two).await.status, 200, "the other key's bucket is full");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_give_a_tenants_admin_its_own_counts_and_the_operator_the_whole_server() {
    let app = spawn_app_with_keys().await;
    let acme = tenant(&app, "acme").await;
    let beta = tenant(&app, "beta").await;
    let r = call(&app, Some(&beta.member.key), "POST /v1/datasets", &beta).await;
    assert_eq!(r.status, 201, "{}", r.text());
    let operator = app.make_key(bopah::auth::DEFAULT_TENANT, Role::Admin).await;
    let mut seen = Vec::new();
    for key in [&acme.admin.key, &beta.admin.key, &operator.key] {
        let r = app
            .send_as(Some(key), Method::GET, "/metrics", None, String::new())
            .await;
        assert_eq!(r.status, 200, "{}", r.text());
        seen.push(r.text());
    }
    // Each tenant's own rows (acme: 1 dataset, 1 queued job; beta: 2 and 1), and no request
    // counters, which count every tenant's traffic.
    for (text, datasets) in [(&seen[0], 1), (&seen[1], 2)] {
        assert!(text.contains(&format!("\nbopah_datasets {datasets}\n")), "{text}");
        assert!(text.contains("bopah_jobs{status=\"queued\"} 1\n"), "{text}");
        assert!(!text.contains("bopah_http_request"), "{text}");
    }
    // The operator tenant's admin: the whole server.
    let server = &seen[2];
    assert!(server.contains("\nbopah_datasets 3\n"), "{server}");
    assert!(server.contains("bopah_jobs{status=\"queued\"} 2\n"), "{server}");
    assert!(
        server.contains("bopah_http_requests_total{method=\"POST\",route=\"/v1/datasets\",status=\"201\"} 3\n"),
        "{server}"
    );
    app.stop().await;
}

/// A tenant's own quotas, set with `bopah tenants quota` beside the running server, replace
/// the server's flags for that tenant alone from its next request on; `GET /v1/quota` reports
/// the limits that hold and what the tenant holds; `default` goes back to the server's value;
/// a bad value is a usage error naming the flag.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tenants_own_quotas_from_the_cli_replace_the_servers_for_it_alone() {
    let app = crate::helpers::spawn_app_with(0, |c| {
        c.auth = bopah::config::AuthMode::Keys;
        c.tenant_max_datasets = Some(2);
        c.tenant_max_steps = Some(1000);
    })
    .await;
    let cli = operator_command(&app);
    let (acme, beta) = (
        app.make_key("acme", Role::Member).await,
        app.make_key("beta", Role::Member).await,
    );
    let quota = |key: &NewKey| {
        let key = key.key.clone();
        let app = &app;
        async move { app.send_as(Some(&key), Method::GET, "/v1/quota", None, "").await }
    };
    let before = quota(&acme).await;
    assert_eq!(before.status, 200, "{}", before.text());
    let q = before.json();
    assert_eq!(
        (
            &q["tenant"],
            &q["max_datasets"],
            &q["max_bytes"],
            &q["max_steps"],
            &q["datasets"],
            &q["own"]
        ),
        (
            &json!("acme"),
            &json!(2),
            &Value::Null,
            &json!(1000),
            &json!(0),
            &json!([])
        )
    );

    let (code, out, err) = cli(&[
        "tenants",
        "quota",
        "--tenant",
        "acme",
        "--max-datasets",
        "3",
        "--max-steps",
        "10",
    ]);
    assert_eq!(code, Some(0), "{err}");
    let set: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(set["own"], json!(["max_datasets", "max_steps"]));

    // Steps: acme's own 10, on a continuous dataset.
    let continuous = upload_pendulum(&app, &acme).await;
    let job = |steps: u64| bc_job(&app, &acme, &continuous, steps);
    let r = job(100).await;
    assert_eq!((r.status, r.error_code()), (429, "quota_steps_exceeded".to_string()));
    assert!(r.text().contains("quota of 10 steps"), "{}", r.text());

    // Datasets: acme's own 3 (the continuous one and two more), beta's the server's 2.
    let small = jsonl(&fixture_rows("N100")[..10]);
    for _ in 0..2 {
        assert_eq!(upload(&app, &acme, &small).await.status, 201);
    }
    let r = upload(&app, &acme, &small).await;
    assert_eq!((r.status, r.error_code()), (429, "quota_datasets_exceeded".to_string()));
    assert!(r.text().contains("already has 3 datasets"), "{}", r.text());
    for _ in 0..2 {
        assert_eq!(upload(&app, &beta, &small).await.status, 201);
    }
    let r = upload(&app, &beta, &small).await;
    assert_eq!((r.status, r.error_code()), (429, "quota_datasets_exceeded".to_string()));
    assert!(r.text().contains("already has 2 datasets"), "{}", r.text());

    // What acme holds: its three datasets' bytes, as the datasets report them.
    let listed = app
        .send_as(Some(&acme.key), Method::GET, "/v1/datasets", None, "")
        .await
        .json();
    let bytes: i64 = listed["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["bytes"].as_i64().unwrap())
        .sum();
    let q = quota(&acme).await.json();
    assert_eq!(
        (
            &q["max_datasets"],
            &q["max_steps"],
            &q["datasets"],
            &q["bytes"],
            &q["active_jobs"]
        ),
        (&json!(3), &json!(10), &json!(3), &json!(bytes), &json!(0))
    );
    assert_eq!(q["own"], json!(["max_datasets", "max_steps"]));
    assert_eq!(quota(&beta).await.json()["datasets"], 2);

    // `default`: the server's 1000 steps again; the other quota stays.
    let (code, _, err) = cli(&["tenants", "quota", "--tenant", "acme", "--max-steps", "default"]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(job(100).await.status, 202);
    assert_eq!(quota(&acme).await.json()["active_jobs"], 1);
    let (code, out, _) = cli(&["tenants", "list"]);
    assert_eq!(code, Some(0));
    let listed: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(listed["tenants"].as_array().unwrap().len(), 1);
    assert_eq!(
        (
            &listed["tenants"][0]["tenant"],
            &listed["tenants"][0]["max_datasets"],
            &listed["tenants"][0]["max_steps"]
        ),
        (&json!("acme"), &json!(3), &Value::Null)
    );

    // Bad values: usage errors naming the flag, nothing changed.
    for (args, flag) in [
        (vec!["--tenant", "acme", "--max-datasets", "-1"], "--max-datasets"),
        (vec!["--tenant", "acme", "--max-bytes", "lots"], "--max-bytes"),
        (vec!["--tenant", "Not A Name", "--max-bytes", "5"], "--tenant"),
    ] {
        let (code, _, err) = cli(&[&["tenants", "quota"][..], &args].concat());
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains(flag), "{args:?}: {err}");
    }
    assert_eq!(quota(&acme).await.json()["max_datasets"], 3);
    app.run_pending_jobs().await;
    app.stop().await;
}
