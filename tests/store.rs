//! The store: its hold on its data directory (`Store::close` releases the lock only once no other
//! clone is left; this binary spawns no child processes, so a lock seen here is this process's
//! own: no forked child holds a copy of the descriptor), and how a job's end meets a cancel.

use bopah::vocabulary::{Algorithm, DatasetKind, ErrorCode, JobStatus};
use std::time::{Duration, Instant};

use bopah::store::{Store, StoreError};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn close_waits_for_the_last_clone_then_frees_the_directory() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).await.unwrap();
    let clone = store.clone();
    let held = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(150)).await;
        drop(clone);
    });
    let start = Instant::now();
    assert!(store.close(Duration::from_secs(10)).await, "released");
    assert!(
        start.elapsed() >= Duration::from_millis(150),
        "returned before the clone was dropped"
    );
    held.await.unwrap();
    assert!(Store::open(dir.path()).await.is_ok(), "free at once after close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn close_leaves_the_lock_to_a_clone_that_outlives_the_wait() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).await.unwrap();
    let clone = store.clone();
    assert!(!store.close(Duration::from_millis(50)).await, "not released");
    let again = Store::open(dir.path()).await;
    assert!(matches!(again, Err(StoreError::InUse(_))), "{again:?}");
    sqlx::query("SELECT 1")
        .execute(&clone.pool)
        .await
        .expect("the clone's pool still works");
    drop(clone);
    assert!(Store::open(dir.path()).await.is_ok(), "free once the clone is gone");
}

fn dataset_row(id: &str) -> bopah::store::datasets::DatasetRow {
    bopah::store::datasets::DatasetRow {
        id: id.into(),
        name: "d".into(),
        kind: DatasetKind::Tabular,
        format: "jsonl".into(),
        episodes: 1,
        transitions: 1,
        states: 2,
        actions: 2,
        bytes: 1,
        sha256: "0".repeat(64),
        path: "datasets/d.jsonl".into(),
        summary: "{}".into(),
        created_at: bopah::store::now(),
        observation_dim: None,
        action_dim: None,
        tenant: "default".into(),
    }
}

fn policy_row(job_id: &str) -> bopah::store::policies::PolicyRow {
    bopah::store::policies::PolicyRow {
        id: format!("p-{job_id}"),
        job_id: job_id.into(),
        dataset_id: "d".into(),
        kind: DatasetKind::Tabular,
        algorithm: Algorithm::Bopah,
        states: 2,
        actions: 2,
        path: "policies/p.json".into(),
        sha256: "0".repeat(64),
        created_at: bopah::store::now(),
        observation_dim: None,
        action_dim: None,
        tenant: "default".into(),
    }
}

/// A running job, claimed; its lease token.
async fn running_job(store: &Store, id: &str) -> String {
    let job = bopah::store::jobs::NewJob {
        id,
        dataset_id: "d",
        algorithm: Algorithm::Bopah,
        params: "{}",
        seed: 0,
        spec: None,
        tenant: "default",
    };
    let enqueued = bopah::store::jobs::insert(&store.pool, job, i64::MAX, None)
        .await
        .unwrap();
    assert!(
        matches!(enqueued, bopah::store::jobs::Enqueued::Queued(_)),
        "the dataset exists"
    );
    claim(store, Duration::from_secs(30))
        .await
        .map(|(claimed, token)| {
            assert_eq!((claimed.id.as_str(), claimed.status.as_str()), (id, "running"));
            token
        })
        .unwrap()
}

/// Claim the next job with a lease of `lease`: the row and its token.
async fn claim(store: &Store, lease: Duration) -> Option<(bopah::store::jobs::JobRow, String)> {
    let claimed = bopah::store::jobs::claim_next(&store.pool, store.backend, "test:1", lease)
        .await
        .unwrap()?;
    let token = claimed.lease_token.clone().expect("a claim has a lease token");
    Some((claimed, token))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancel_answered_requested_wins_over_a_result_committed_after_it() {
    use bopah::store::jobs::{cancel, get, CancelOutcome};
    use bopah::store::policies::{finish_succeeded, result_of, Finished};
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).await.unwrap();
    bopah::store::datasets::insert(&store.pool, &dataset_row("d"), &Default::default(), None)
        .await
        .unwrap();

    // Cancel first (the API answers 202), then the worker commits its result: canceled.
    let token = running_job(&store, "j1").await;
    assert!(matches!(
        cancel(&store.pool, "j1").await.unwrap(),
        CancelOutcome::Requested(_)
    ));
    let ended = finish_succeeded(&store.pool, &policy_row("j1"), "{}", &token)
        .await
        .unwrap();
    assert_eq!(ended, Finished::Canceled);
    let job = get(&store.pool, "j1").await.unwrap().unwrap();
    assert_eq!(
        (job.status.as_str(), job.error_code.as_deref()),
        ("canceled", Some("canceled"))
    );
    assert_eq!(job.policy_id, None);
    assert_eq!(result_of(&store.pool, "j1").await.unwrap(), None, "no result row");
    assert_eq!(
        bopah::store::policies::get(&store.pool, "p-j1").await.unwrap(),
        None,
        "no policy row"
    );

    // The result first, then the cancel: succeeded, and the cancel finds it finished (409).
    let token = running_job(&store, "j2").await;
    let ended = finish_succeeded(&store.pool, &policy_row("j2"), "{}", &token)
        .await
        .unwrap();
    assert_eq!(ended, Finished::Succeeded);
    match cancel(&store.pool, "j2").await.unwrap() {
        CancelOutcome::Finished(row) => assert_eq!(row.status, JobStatus::Succeeded),
        other => panic!("{other:?}"),
    }

    // A requested cancel also wins over a failure.
    let token = running_job(&store, "j3").await;
    assert!(matches!(
        cancel(&store.pool, "j3").await.unwrap(),
        CancelOutcome::Requested(_)
    ));
    bopah::store::jobs::finish_unsuccessfully(
        &store.pool,
        "j3",
        &token,
        JobStatus::Failed,
        ErrorCode::Internal,
        "boom",
    )
    .await
    .unwrap();
    let job = get(&store.pool, "j3").await.unwrap().unwrap();
    assert_eq!(
        (job.status.as_str(), job.error_code.as_deref()),
        ("canceled", Some("canceled"))
    );
    drop(store);
}

/// A data directory made by an earlier version (migrations 0001-0003, a continuous policy's
/// vector sizes kept in `states` and `actions`) opens with this one: migration 0004 moves them
/// into their own columns, a tabular row is left as it was, and 0007 gives every row the
/// `default` tenant.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_made_by_the_previous_migrations_opens_and_keeps_its_policies() {
    use sqlx::sqlite::{SqliteConnectOptions, SqlitePoolOptions};
    let dir = tempfile::tempdir().unwrap();
    let earlier = tempfile::tempdir().unwrap();
    let migrations = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations");
    for name in ["0001_initial.sql", "0002_continuous_datasets.sql", "0003_job_rate.sql"] {
        std::fs::copy(migrations.join(name), earlier.path().join(name)).unwrap();
    }
    {
        let options = SqliteConnectOptions::new()
            .filename(dir.path().join("bopah.db"))
            .create_if_missing(true);
        let pool = SqlitePoolOptions::new().connect_with(options).await.unwrap();
        sqlx::migrate::Migrator::new(earlier.path())
            .await
            .unwrap()
            .run(&pool)
            .await
            .unwrap();
        // The schema of 0003: no tenant yet.
        sqlx::query(
            "INSERT INTO datasets (id, name, kind, format, episodes, transitions, states, actions, bytes, sha256, path, summary, created_at)
             VALUES ('d', 'd', 'tabular', 'jsonl', 1, 1, 2, 2, 1, '0', 'datasets/d.jsonl', '{}', 'then')",
        )
        .execute(&pool)
        .await
        .unwrap();
        for (job, kind, algorithm, states, actions) in
            [("jc", "continuous", "klac", 3, 1), ("jt", "tabular", "bopah", 50, 4)]
        {
            // The schema of 0003: no spec column yet.
            sqlx::query(
                "INSERT INTO jobs (id, dataset_id, algorithm, params, seed, status, enqueued_at)
                 VALUES (?, 'd', ?, '{}', 0, 'queued', 'then')",
            )
            .bind(job)
            .bind(algorithm)
            .execute(&pool)
            .await
            .unwrap();
            sqlx::query(
                "INSERT INTO policies (id, job_id, dataset_id, kind, algorithm, states, actions, path, sha256, created_at)
                 VALUES (?, ?, 'd', ?, ?, ?, ?, 'policies/p.json', '0', 'then')",
            )
            .bind(format!("p-{job}"))
            .bind(job)
            .bind(kind)
            .bind(algorithm)
            .bind(states)
            .bind(actions)
            .execute(&pool)
            .await
            .unwrap();
        }
        pool.close().await;
    }
    let store = Store::open(dir.path()).await.expect("the earlier database opens");
    let c = bopah::store::policies::get(&store.pool, "p-jc").await.unwrap().unwrap();
    assert_eq!(
        (c.states, c.actions, c.observation_dim, c.action_dim),
        (0, 0, Some(3), Some(1))
    );
    let t = bopah::store::policies::get(&store.pool, "p-jt").await.unwrap().unwrap();
    assert_eq!(
        (t.states, t.actions, t.observation_dim, t.action_dim),
        (50, 4, None, None)
    );
    // Migration 0007: everything from before tenants is the default tenant's.
    assert_eq!((c.tenant.as_str(), t.tenant.as_str()), ("default", "default"));
    let d = bopah::store::datasets::get(&store.pool, "d").await.unwrap().unwrap();
    assert_eq!(d.tenant, "default");
    let listed = bopah::store::policies::list(&store.pool, "default", 10, 0)
        .await
        .unwrap();
    assert_eq!(listed.len(), 2);
    assert!(bopah::store::policies::list(&store.pool, "acme", 10, 0)
        .await
        .unwrap()
        .is_empty());
    drop(store);
}
