//! The job queue and its workers: jobs are rows of the `jobs` table (see [`crate::store::jobs`]);
//! `N` worker tasks claim them one at a time, run the algorithm on a blocking thread (never on
//! the async runtime), write progress to the store at most every [`PROGRESS_INTERVAL`], and store
//! the policy and result in one transaction.
//!
//! Cancellation is cooperative: a flag per running job that the algorithm's progress callback
//! polls once per outer step; the worker reads the flag from the store, so a cancel reaches a
//! job on any process. A graceful shutdown raises every running job's shutdown flag; the job
//! stops and goes back to the queue without counting the attempt. A process killed outright
//! leaves its jobs `running`; [`crate::store::jobs::recover_interrupted`] requeues them (or
//! fails them with code `interrupted` after `max_attempts`): the embedded store at its next
//! start, a shared one once their lease has expired ([`spawn_lease_recovery`]). A worker that
//! finds its lease gone stops the job and writes nothing ([`JobControl::lost`]).

pub mod continuous_trainer;
pub mod progress_rate;
pub mod result;
pub mod tabular_trainer;
pub mod threads;
pub mod trainer;
pub mod worker;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::{broadcast, watch, Notify};

use crate::store::Store;

/// How often a running job's progress reaches the store (and event streams).
pub const PROGRESS_INTERVAL: Duration = Duration::from_millis(200);

/// How long a claim lasts unless renewed (`--lease-seconds`).
pub const DEFAULT_LEASE: Duration = Duration::from_secs(30);

/// Called on the job's thread at every progress report, with the job's id and step, before
/// the job looks at its flags: what the queue's owner injects to watch jobs step by step (the
/// tests use it to place a cancel between two steps; nothing is installed by default).
pub type ProgressObserver = Arc<dyn Fn(&str, u64) + Send + Sync>;

/// Flags a running job's progress callback polls, and the observer it reports to.
#[derive(Default)]
pub struct JobControl {
    /// A client asked to cancel.
    pub cancel: AtomicBool,
    /// The server is stopping: requeue, do not cancel.
    pub shutdown: AtomicBool,
    /// The job's lease was lost (another attempt holds the job): stop and write nothing.
    pub lost: AtomicBool,
    job_id: String,
    observer: Option<ProgressObserver>,
}

impl std::fmt::Debug for JobControl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobControl")
            .field("cancel", &self.cancel)
            .field("shutdown", &self.shutdown)
            .field("lost", &self.lost)
            .field("job_id", &self.job_id)
            .field("observed", &self.observer.is_some())
            .finish()
    }
}

impl JobControl {
    pub fn should_stop(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
            || self.shutdown.load(Ordering::Relaxed)
            || self.lost.load(Ordering::Relaxed)
    }

    /// What a progress callback answers the algorithm at `step`: stop on cancel or shutdown
    /// (after the observer, if any, has seen the step).
    pub fn flow(&self, step: u64) -> std::ops::ControlFlow<()> {
        if let Some(observe) = &self.observer {
            observe(&self.job_id, step);
        }
        if self.should_stop() {
            std::ops::ControlFlow::Break(())
        } else {
            std::ops::ControlFlow::Continue(())
        }
    }
}

/// Shared state of the queue: the store, the wake-up signal for idle workers, the running
/// jobs' flags and the change notifications that event streams follow.
#[derive(Debug)]
pub struct JobQueue {
    pub store: Store,
    wake: Notify,
    /// Sends the id of a job whose status or progress changed.
    changes: broadcast::Sender<String>,
    running: Mutex<HashMap<String, Arc<JobControl>>>,
    stopping: watch::Sender<bool>,
    observer: ObserverSlot,
    /// How long a claim lasts unless renewed.
    pub lease: Duration,
    /// This process, as the `worker` column names it: `host:pid`.
    name: String,
}

/// The queue's progress observer, if one was installed.
#[derive(Default)]
struct ObserverSlot(Mutex<Option<ProgressObserver>>);

impl std::fmt::Debug for ObserverSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.lock().unwrap().is_some() {
            "Some(observer)"
        } else {
            "None"
        })
    }
}

impl JobQueue {
    /// A queue whose claims last [`DEFAULT_LEASE`].
    pub fn new(store: Store) -> Arc<JobQueue> {
        JobQueue::with_lease(store, DEFAULT_LEASE)
    }

    pub fn with_lease(store: Store, lease: Duration) -> Arc<JobQueue> {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "localhost".into());
        Arc::new(JobQueue {
            lease,
            name: format!("{host}:{}", std::process::id()),
            store,
            wake: Notify::new(),
            changes: broadcast::channel(1024).0,
            running: Mutex::new(HashMap::new()),
            stopping: watch::channel(false).0,
            observer: ObserverSlot::default(),
        })
    }

    /// What the `worker` column of a job this process claims says.
    pub fn worker_name(&self) -> String {
        self.name.clone()
    }

    /// Report every progress step of the jobs started from now on to `observer`.
    pub fn observe_progress(&self, observer: ProgressObserver) {
        *self.observer.0.lock().unwrap() = Some(observer);
    }

    /// A job was enqueued: wake one idle worker.
    pub fn enqueued(&self, id: &str) {
        self.wake.notify_one();
        self.changed(id);
    }

    /// Tell event streams that the job changed.
    pub fn changed(&self, id: &str) {
        let _ = self.changes.send(id.to_string());
    }

    /// Follow changes (ids of jobs that changed).
    pub fn subscribe(&self) -> broadcast::Receiver<String> {
        self.changes.subscribe()
    }

    /// Raise the cancel flag of a running job (no-op if it is not running here).
    pub fn request_cancel(&self, id: &str) {
        if let Some(c) = self.running.lock().unwrap().get(id) {
            c.cancel.store(true, Ordering::Relaxed);
        }
    }

    pub fn is_stopping(&self) -> bool {
        *self.stopping.borrow()
    }

    /// Stop claiming jobs and ask running ones to stop for requeueing.
    pub fn begin_shutdown(&self) {
        self.stopping.send_replace(true);
        for c in self.running.lock().unwrap().values() {
            c.shutdown.store(true, Ordering::Relaxed);
        }
        self.wake.notify_waiters();
    }

    fn register(&self, id: &str) -> Arc<JobControl> {
        let c = Arc::new(JobControl {
            job_id: id.to_string(),
            observer: self.observer.0.lock().unwrap().clone(),
            ..JobControl::default()
        });
        if self.is_stopping() {
            c.shutdown.store(true, Ordering::Relaxed);
        }
        self.running.lock().unwrap().insert(id.to_string(), c.clone());
        c
    }

    fn unregister(&self, id: &str) {
        self.running.lock().unwrap().remove(id);
    }

    /// Wait until a job may be available (woken, a second passed, or shutdown began).
    async fn idle(&self) {
        let mut stop = self.stopping.subscribe();
        if *stop.borrow_and_update() {
            return;
        }
        tokio::select! {
            _ = self.wake.notified() => {}
            _ = tokio::time::sleep(Duration::from_secs(1)) => {}
            _ = stop.changed() => {}
        }
    }
}

/// On a shared store: every `lease / 3`, put back in the queue the running jobs whose lease
/// expired (their worker died or was cut off), until shutdown. Every process may run one;
/// the recovery is one transaction, so two of them never requeue a job twice.
pub fn spawn_lease_recovery(queue: &Arc<JobQueue>, max_attempts: i64) -> tokio::task::JoinHandle<()> {
    let q = queue.clone();
    tokio::spawn(async move {
        let mut stop = q.stopping.subscribe();
        loop {
            match crate::store::jobs::recover_interrupted(&q.store.pool, max_attempts, Some(&crate::store::now())).await
            {
                Ok(r) => {
                    if !r.requeued.is_empty() || !r.failed.is_empty() {
                        tracing::warn!(requeued = ?r.requeued, failed = ?r.failed, "recovered jobs whose lease expired");
                        q.wake.notify_waiters();
                        let _ = crate::store::jobs::announce(&q.store.pool, q.store.backend).await;
                        for id in r.requeued.iter().chain(&r.failed) {
                            q.changed(id);
                        }
                    }
                }
                Err(e) => tracing::warn!(error = %e, "lease recovery could not reach the store"),
            }
            tokio::select! {
                _ = tokio::time::sleep(q.lease / 3) => {}
                _ = stop.changed() => {}
            }
            if *stop.borrow() {
                return;
            }
        }
    })
}

/// On a shared store: wake an idle worker of this process whenever any process announces a
/// job (`LISTEN bopah_jobs`), so a job submitted to another server starts at once rather than
/// at the next once-a-second poll. Reconnects after a lost connection; stops at shutdown.
pub fn spawn_queue_listener(queue: &Arc<JobQueue>) -> Option<tokio::task::JoinHandle<()>> {
    let url = queue.store.database_url.clone()?;
    let q = queue.clone();
    Some(tokio::spawn(async move {
        let mut stop = q.stopping.subscribe();
        while !*stop.borrow() {
            let listened = async {
                let mut listener = sqlx::postgres::PgListener::connect(&url).await?;
                listener.listen(crate::store::jobs::QUEUE_CHANNEL).await?;
                loop {
                    listener.recv().await?;
                    q.wake.notify_one();
                }
                #[allow(unreachable_code)]
                Ok::<(), sqlx::Error>(())
            };
            tokio::select! {
                r = listened => {
                    if let Err(e) = r {
                        tracing::warn!(error = %e, "the queue's notification listener lost its connection; reconnecting");
                    }
                    tokio::select! {
                        _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                        _ = stop.changed() => {}
                    }
                }
                _ = stop.changed() => {}
            }
        }
    }))
}

/// Start `n` worker tasks.
pub fn spawn_workers(queue: &Arc<JobQueue>, n: usize) -> Vec<tokio::task::JoinHandle<()>> {
    (0..n)
        .map(|i| {
            let q = queue.clone();
            tokio::spawn(async move { worker::work(q, i).await })
        })
        .collect()
}
