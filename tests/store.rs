//! The store's hold on its data directory: `Store::close` releases the lock only once no other
//! clone is left. (This binary spawns no child processes, so a lock seen here is this process's
//! own: no forked child holds a copy of the descriptor.)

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
