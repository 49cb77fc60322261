//! The store: its hold on its data directory (`Store::close` releases the lock only once no other
//! clone is left; this binary spawns no child processes, so a lock seen here is this process's
//! own: no forked child holds a copy of the descriptor), how a job's end meets a cancel, and
//! the queue's leases. The tests of the queue run on PostgreSQL too when
//! `BOPAH_TEST_DATABASE_URL` names a server.

#[path = "support/postgres.rs"]
mod postgres;

use bopah::vocabulary::{Algorithm, DatasetKind, ErrorCode, JobStatus};
use std::time::{Duration, Instant};

use bopah::store::{Store, StoreError};

/// A store on `dir`: a fresh PostgreSQL database (payloads in `dir`) when the tests have a
/// server, else the embedded SQLite one.
async fn test_store(dir: &std::path::Path) -> Store {
    let database = match postgres::fresh_database().await {
        Some(url) => bopah::store::Database::Postgres(url),
        None => bopah::store::Database::Embedded,
    };
    Store::open_with(&database, dir).await.unwrap()
}

/// `n` queued jobs on dataset `d` (made first), ids `j0`, `j1`, ...
async fn queued_jobs(store: &Store, n: usize) -> Vec<String> {
    bopah::store::datasets::insert(&store.pool, &dataset_row("d"), &Default::default(), None)
        .await
        .unwrap();
    let mut ids = Vec::new();
    for i in 0..n {
        let id = format!("j{i}");
        let job = bopah::store::jobs::NewJob {
            id: &id,
            dataset_id: "d",
            algorithm: Algorithm::Bopah,
            params: "{}",
            seed: 0,
            spec: None,
            tenant: "default",
        };
        bopah::store::jobs::insert(&store.pool, job, &Default::default(), None)
            .await
            .unwrap();
        ids.push(id);
    }
    ids
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expired_lease_goes_back_to_the_queue_and_fences_its_old_holder() {
    use bopah::jobs::progress_rate::Rate;
    use bopah::store::jobs::{finish_unsuccessfully, get, recover_interrupted, renew_lease, update_progress};
    use bopah::store::policies::{finish_succeeded, Finished};
    let dir = tempfile::tempdir().unwrap();
    let store = test_store(dir.path()).await;
    queued_jobs(&store, 2).await;
    // j0 under a lease that expires at once, j1 under a long one.
    let (first, old) = claim(&store, Duration::ZERO).await.unwrap();
    let (second, _) = claim(&store, Duration::from_secs(600)).await.unwrap();
    assert_eq!((first.id.as_str(), second.id.as_str(), first.attempts), ("j0", "j1", 1));
    assert_eq!(first.worker.as_deref(), Some("test:1"));
    tokio::time::sleep(Duration::from_millis(5)).await;
    let recovered = recover_interrupted(&store.pool, 3, Some(&bopah::store::now()))
        .await
        .unwrap();
    assert_eq!(recovered.requeued, ["j0"], "only the expired lease is recovered");
    assert!(recovered.failed.is_empty());
    assert_eq!(
        get(&store.pool, "j1").await.unwrap().unwrap().status,
        JobStatus::Running
    );

    // The old holder is fenced: every write under its token does nothing.
    assert!(!renew_lease(&store.pool, "j0", &old, Duration::from_secs(30))
        .await
        .unwrap());
    assert!(
        !update_progress(&store.pool, "j0", &old, 5, 10, "late", Rate::default())
            .await
            .unwrap()
    );
    let (again, new) = claim(&store, Duration::from_secs(600)).await.unwrap();
    assert_eq!(
        (again.id.as_str(), again.attempts),
        ("j0", 2),
        "reclaimed, the attempt counted"
    );
    assert_ne!(old, new, "a fresh token per claim");
    finish_unsuccessfully(&store.pool, "j0", &old, JobStatus::Failed, ErrorCode::Internal, "late")
        .await
        .unwrap();
    assert_eq!(
        finish_succeeded(&store.pool, &policy_row("j0"), "{}", &old)
            .await
            .unwrap(),
        Finished::NotRunning
    );
    let row = get(&store.pool, "j0").await.unwrap().unwrap();
    assert_eq!(
        (row.status, row.progress_step),
        (JobStatus::Running, 0),
        "nothing of the old attempt landed"
    );
    assert!(bopah::store::policies::get(&store.pool, "p-j0")
        .await
        .unwrap()
        .is_none());

    // The new holder renews and commits, once.
    assert!(renew_lease(&store.pool, "j0", &new, Duration::from_secs(30))
        .await
        .unwrap());
    assert!(update_progress(&store.pool, "j0", &new, 5, 10, "ok", Rate::default())
        .await
        .unwrap());
    assert_eq!(
        finish_succeeded(&store.pool, &policy_row("j0"), "{}", &new)
            .await
            .unwrap(),
        Finished::Succeeded
    );
    let row = get(&store.pool, "j0").await.unwrap().unwrap();
    assert_eq!((row.status, row.lease_token), (JobStatus::Succeeded, None));
    assert_eq!(
        finish_succeeded(&store.pool, &policy_row("j0"), "{}", &new)
            .await
            .unwrap(),
        Finished::NotRunning
    );
}

/// A holder stopped inside its finishing transaction (SIGSTOP between the UPDATE of its job
/// and the COMMIT) keeps the job's row locked. The server ends that idle session after
/// `IDLE_TRANSACTION_TIMEOUT`, so the lease recovery goes on instead of waiting for the holder
/// forever, and the holder's late commit lands nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_holder_stopped_inside_its_transaction_does_not_block_the_recovery() {
    use bopah::store::jobs::{get, recover_interrupted};
    use bopah::store::IDLE_TRANSACTION_TIMEOUT;
    let dir = tempfile::tempdir().unwrap();
    let store = test_store(dir.path()).await;
    if store.backend != bopah::store::Backend::Postgres {
        return; // The embedded store has one process: nothing can stop half-way beside it.
    }
    queued_jobs(&store, 1).await;
    let (_, token) = claim(&store, Duration::ZERO).await.unwrap();
    let mut stalled = store.pool.begin().await.unwrap();
    let locked = sqlx::query("UPDATE jobs SET progress_message = 'finishing' WHERE id = 'j0' AND lease_token = $1")
        .bind(&token)
        .execute(&mut *stalled)
        .await
        .unwrap()
        .rows_affected();
    assert_eq!(locked, 1, "the holder has the row");
    tokio::time::sleep(Duration::from_millis(5)).await; // past the lease's expiry

    let start = Instant::now();
    let recovered = tokio::time::timeout(
        IDLE_TRANSACTION_TIMEOUT * 3,
        recover_interrupted(&store.pool, 3, Some(&bopah::store::now())),
    )
    .await
    .expect("the recovery waited on the stopped holder past three idle timeouts")
    .unwrap();
    assert_eq!(recovered.requeued, ["j0"]);
    assert!(
        start.elapsed() >= IDLE_TRANSACTION_TIMEOUT / 2,
        "the row was locked: the recovery could only go on once the server ended the idle session"
    );
    assert!(stalled.commit().await.is_err(), "the holder's session was ended");
    let row = get(&store.pool, "j0").await.unwrap().unwrap();
    assert_eq!(
        (row.status, row.lease_token, row.progress_message.as_str()),
        (JobStatus::Queued, None, "requeued after an interrupted attempt")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_past_its_attempts_fails_when_its_lease_expires() {
    use bopah::store::jobs::{get, recover_interrupted};
    let dir = tempfile::tempdir().unwrap();
    let store = test_store(dir.path()).await;
    queued_jobs(&store, 1).await;
    for attempt in 1..=2 {
        let (row, _) = claim(&store, Duration::ZERO).await.unwrap();
        assert_eq!(row.attempts, attempt);
        tokio::time::sleep(Duration::from_millis(5)).await;
        let r = recover_interrupted(&store.pool, 2, Some(&bopah::store::now()))
            .await
            .unwrap();
        let (requeued, failed) = (r.requeued.len(), r.failed.len());
        assert_eq!((requeued, failed), if attempt < 2 { (1, 0) } else { (0, 1) });
    }
    let row = get(&store.pool, "j0").await.unwrap().unwrap();
    assert_eq!(
        (row.status, row.error_code.as_deref()),
        (JobStatus::Failed, Some("interrupted"))
    );
    assert!(claim(&store, Duration::ZERO).await.is_none(), "nothing left to claim");
}

/// Eight claimers race over 60 jobs: each job is claimed exactly once (on PostgreSQL through
/// `FOR UPDATE SKIP LOCKED`, on SQLite through its one writer).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_claims_never_give_one_job_to_two_workers() {
    let dir = tempfile::tempdir().unwrap();
    let store = test_store(dir.path()).await;
    let ids = queued_jobs(&store, 60).await;
    let claimers: Vec<_> = (0..8)
        .map(|w| {
            let store = store.clone();
            tokio::spawn(async move {
                let mut got = Vec::new();
                while let Some(row) = bopah::store::jobs::claim_next(
                    &store.pool,
                    store.backend,
                    &format!("w{w}"),
                    Duration::from_secs(60),
                )
                .await
                .unwrap()
                {
                    got.push(row.id);
                }
                got
            })
        })
        .collect();
    let mut claimed = Vec::new();
    for c in claimers {
        claimed.extend(c.await.unwrap());
    }
    claimed.sort_by_key(|id| id[1..].parse::<u32>().unwrap());
    assert_eq!(claimed, ids, "every job once, none twice");
}

/// On a shared payload directory a file no row refers to is removed at start-up only once it
/// is an hour old: a younger one may be another server's upload in flight.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shared_store_removes_only_old_unreferenced_files() {
    let Some(url) = postgres::fresh_database().await else {
        return; // The embedded store removes them at once (tests/service/lifecycle.rs).
    };
    let dir = tempfile::tempdir().unwrap();
    let database = bopah::store::Database::Postgres(url);
    drop(Store::open_with(&database, dir.path()).await.unwrap());
    let (young, old) = (
        dir.path().join("datasets/young.jsonl"),
        dir.path().join("datasets/old.jsonl"),
    );
    let part = dir.path().join("uploads/old.part");
    for f in [&young, &old, &part] {
        std::fs::write(f, b"{}").unwrap();
    }
    let two_hours_ago = std::time::SystemTime::now() - Duration::from_secs(7200);
    for f in [&old, &part] {
        std::fs::File::options()
            .write(true)
            .open(f)
            .unwrap()
            .set_modified(two_hours_ago)
            .unwrap();
    }
    let _store = Store::open_with(&database, dir.path()).await.unwrap();
    assert!(young.exists(), "a young file is left to its writer");
    assert!(!old.exists() && !part.exists(), "old unreferenced files are removed");
}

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
    let enqueued = bopah::store::jobs::insert(&store.pool, job, &Default::default(), None)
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
    let store = test_store(dir.path()).await;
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

/// Quotas hold under concurrency: 16 inserts of one tenant at once, against a quota of 5
/// datasets (the server's) and then of 3 active jobs (the tenant's own, the server's being
/// 10), store exactly 5 datasets and 3 jobs, on either backend (on PostgreSQL the tenant's
/// quota lock orders them; without it several see the same count).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn racing_inserts_of_one_tenant_stop_exactly_at_its_quotas() {
    use bopah::store::datasets::Stored;
    use bopah::store::jobs::Enqueued;
    let dir = tempfile::tempdir().unwrap();
    let store = test_store(dir.path()).await;
    let quotas = bopah::config::TenantQuotas {
        max_datasets: 5,
        ..Default::default()
    };
    let uploads: Vec<_> = (0..16)
        .map(|i| {
            let store = store.clone();
            tokio::spawn(async move {
                let id = format!("d{i}");
                let stored = bopah::store::datasets::insert(&store.pool, &dataset_row(&id), &quotas, None)
                    .await
                    .unwrap();
                (id, stored)
            })
        })
        .collect();
    let mut inserted = Vec::new();
    for upload in uploads {
        match upload.await.unwrap() {
            (id, Stored::Inserted) => inserted.push(id),
            (_, Stored::OverQuota(quota, limit)) => assert_eq!((quota, limit), (bopah::config::Quota::Datasets, 5)),
            (_, Stored::KeyTaken) => panic!("no key was given"),
        }
    }
    assert_eq!(inserted.len(), 5, "answers: exactly the quota inserted");
    let count = bopah::store::datasets::count(&store.pool, Some("default"))
        .await
        .unwrap();
    assert_eq!(count, 5, "rows: exactly the quota stored");

    let own = bopah::store::tenant_quotas::QuotaOverrides {
        max_active_jobs: Some(3),
        ..Default::default()
    };
    bopah::store::tenant_quotas::set(&store.pool, "default", &own)
        .await
        .unwrap();
    let submissions: Vec<_> = (0..16)
        .map(|i| {
            let store = store.clone();
            let dataset = inserted[0].clone();
            let defaults = bopah::config::TenantQuotas {
                max_active_jobs: 10,
                ..Default::default()
            };
            tokio::spawn(async move {
                let id = format!("j{i}");
                let job = bopah::store::jobs::NewJob {
                    id: &id,
                    dataset_id: &dataset,
                    algorithm: Algorithm::Bopah,
                    params: "{}",
                    seed: 0,
                    spec: None,
                    tenant: "default",
                };
                bopah::store::jobs::insert(&store.pool, job, &defaults, None)
                    .await
                    .unwrap()
            })
        })
        .collect();
    let mut queued = 0;
    for submission in submissions {
        match submission.await.unwrap() {
            Enqueued::Queued(_) => queued += 1,
            Enqueued::OverQuota(limit) => assert_eq!(limit, 3, "the tenant's own quota"),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(queued, 3);
    let (rows,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM jobs")
        .fetch_one(&store.pool)
        .await
        .unwrap();
    assert_eq!(rows, 3);
}

/// A tenant's own quotas replace the server's one by one, `set` makes a new tenant and drops
/// the row of one left with none, a negative limit is refused by the table, and the usage
/// counts only the tenant's own datasets and its queued and running jobs.
#[tokio::test]
async fn a_tenants_own_quotas_replace_the_servers_one_by_one() {
    use bopah::store::tenant_quotas::{self, QuotaOverrides};
    let dir = tempfile::tempdir().unwrap();
    let store = test_store(dir.path()).await;
    let defaults = bopah::config::TenantQuotas {
        max_bytes: 100,
        max_datasets: 4,
        max_active_jobs: i64::MAX,
        max_steps: 1000,
    };
    let own = QuotaOverrides {
        max_datasets: Some(9),
        max_steps: Some(5),
        ..Default::default()
    };
    tenant_quotas::set(&store.pool, "acme", &own).await.unwrap();
    let tenant: Option<String> = sqlx::query_scalar("SELECT name FROM tenants WHERE name = 'acme'")
        .fetch_optional(&store.pool)
        .await
        .unwrap();
    assert_eq!(tenant.as_deref(), Some("acme"), "the tenant is made");
    let effective = tenant_quotas::effective(&store.pool, "acme", &defaults).await.unwrap();
    assert_eq!(
        effective,
        bopah::config::TenantQuotas {
            max_bytes: 100,
            max_datasets: 9,
            max_active_jobs: i64::MAX,
            max_steps: 5,
        }
    );
    assert_eq!(own.names(), vec!["max_datasets", "max_steps"]);
    assert_eq!(
        tenant_quotas::effective(&store.pool, "beta", &defaults).await.unwrap(),
        defaults,
        "another tenant keeps the server's"
    );
    let listed = tenant_quotas::list(&store.pool).await.unwrap();
    assert_eq!(
        (listed.len(), listed[0].tenant.as_str(), listed[0].quotas),
        (1, "acme", own)
    );

    // Usage: acme's datasets and active jobs only.
    let mut row = dataset_row("a1");
    row.tenant = "acme".into();
    row.bytes = 30;
    let stored = bopah::store::datasets::insert(&store.pool, &row, &defaults, None)
        .await
        .unwrap();
    assert!(matches!(stored, bopah::store::datasets::Stored::Inserted));
    bopah::store::datasets::insert(&store.pool, &dataset_row("d1"), &defaults, None)
        .await
        .unwrap();
    let job = bopah::store::jobs::NewJob {
        id: "j1",
        dataset_id: "a1",
        algorithm: Algorithm::Bopah,
        params: "{}",
        seed: 0,
        spec: None,
        tenant: "acme",
    };
    bopah::store::jobs::insert(&store.pool, job, &defaults, None)
        .await
        .unwrap();
    let usage = tenant_quotas::usage(&store.pool, "acme").await.unwrap();
    assert_eq!((usage.bytes, usage.datasets, usage.active_jobs), (30, 1, 1));

    // The bytes quota is still the server's 100: 30 + 80 is past it, and names that limit.
    let mut big = dataset_row("a2");
    big.tenant = "acme".into();
    big.bytes = 80;
    let refused = bopah::store::datasets::insert(&store.pool, &big, &defaults, None)
        .await
        .unwrap();
    assert!(matches!(
        refused,
        bopah::store::datasets::Stored::OverQuota(bopah::config::Quota::Bytes, 100)
    ));

    // A negative limit never reaches the table; no quota left drops the row.
    let negative = sqlx::query("UPDATE tenant_quotas SET max_bytes = -1 WHERE tenant = 'acme'")
        .execute(&store.pool)
        .await;
    assert!(negative.is_err(), "the CHECK refuses a negative limit");
    tenant_quotas::set(&store.pool, "acme", &QuotaOverrides::default())
        .await
        .unwrap();
    assert!(tenant_quotas::list(&store.pool).await.unwrap().is_empty());
    assert_eq!(
        tenant_quotas::effective(&store.pool, "acme", &defaults).await.unwrap(),
        defaults
    );
}
