//! The client's ledger of a crash campaign: every request the server acknowledged, and the
//! checks made against the server after each restart (the invariants of issue 15 §3):
//! - every dataset acknowledged with 201 (and not deleted with an acknowledgement) is there with
//!   the same sha256, and every dataset the server lists is one a client sent whole;
//! - every job acknowledged with 202 exists; once seen finished its status never changes; a
//!   job whose cancel was answered 202 ends canceled;
//! - a succeeded job's policy still answers, with the same probabilities as when first seen;
//! - jobs on the same dataset, algorithm, params and seed that succeeded have identical policies;
//! - after the last restart no job stays queued or running.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Mutex;

use serde::Serialize;
use serde_json::json;

use crate::http_client::Client;

/// What a client sent and the server acknowledged.
#[derive(Debug, Default)]
pub struct Ledger {
    inner: Mutex<Entries>,
}

#[derive(Debug, Default)]
struct Entries {
    /// Acknowledged datasets (201): id -> (sha256, states).
    datasets: BTreeMap<String, (String, u64)>,
    /// Datasets deleted with an acknowledgement.
    deleted: BTreeSet<String>,
    /// Datasets a client asked to delete (answered or not: a kill may cut the answer).
    delete_asked: BTreeSet<String>,
    /// sha256 of every body a client began to upload (acknowledged or not).
    attempted: BTreeSet<String>,
    /// Acknowledged jobs (202): id -> what identifies its result.
    jobs: BTreeMap<String, JobKey>,
    /// The first finished state seen of a job: status, the policy's answer if it succeeded (its
    /// error code if it failed), and whether it took more than one attempt.
    finished: BTreeMap<String, (String, Option<String>, bool)>,
    /// Datasets checked at least once.
    dataset_checked: BTreeSet<String>,
    /// Jobs whose cancel was answered 202: they must end canceled.
    must_cancel: BTreeSet<String>,
    /// Violations found so far.
    violations: Vec<String>,
}

/// The datasets (id, sha256) and jobs a check looks at.
type Chosen = (Vec<(String, String)>, Vec<(String, JobKey)>);

/// Same key, same result.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct JobKey {
    pub dataset: String,
    pub body: String,
    pub states: u64,
}

/// What the checks found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Tally {
    pub datasets_acknowledged: usize,
    pub datasets_deleted: usize,
    pub jobs_acknowledged: usize,
    pub jobs_succeeded: usize,
    pub jobs_canceled: usize,
    pub jobs_failed: usize,
    /// Failed jobs by error code (`interrupted`: started `--max-attempts` times; `dataset_missing`:
    /// its dataset deleted first). An `internal` failure is a violation.
    pub jobs_failed_by_code: BTreeMap<String, usize>,
    /// Succeeded after at least one interrupted attempt.
    pub finished_after_interruption: usize,
    pub rerun_pairs_compared: usize,
    pub rerun_pairs_identical: usize,
    pub violations: Vec<String>,
}

impl Ledger {
    pub fn attempted(&self, sha: &str) {
        self.inner.lock().unwrap().attempted.insert(sha.to_string());
    }

    pub fn dataset(&self, id: &str, sha: &str, states: u64) {
        self.inner
            .lock()
            .unwrap()
            .datasets
            .insert(id.to_string(), (sha.to_string(), states));
    }

    /// Before sending a delete.
    pub fn delete_asked(&self, id: &str) {
        self.inner.lock().unwrap().delete_asked.insert(id.to_string());
    }

    fn was_delete_asked(&self, id: &str) -> bool {
        self.inner.lock().unwrap().delete_asked.contains(id)
    }

    fn was_attempted(&self, sha: &str) -> bool {
        self.inner.lock().unwrap().attempted.contains(sha)
    }

    pub fn deleted(&self, id: &str) {
        self.inner.lock().unwrap().deleted.insert(id.to_string());
    }

    /// A live dataset to train on or delete, with its number of states.
    pub fn pick_dataset(&self, r: usize) -> Option<(String, u64)> {
        let e = self.inner.lock().unwrap();
        let live: Vec<_> = e.datasets.iter().filter(|(id, _)| !e.deleted.contains(*id)).collect();
        (!live.is_empty()).then(|| {
            let (id, (_, s)) = live[r % live.len()];
            (id.clone(), *s)
        })
    }

    pub fn job(&self, id: &str, key: JobKey) {
        self.inner.lock().unwrap().jobs.insert(id.to_string(), key);
    }

    pub fn pick_job(&self, r: usize) -> Option<String> {
        let e = self.inner.lock().unwrap();
        (!e.jobs.is_empty()).then(|| e.jobs.keys().nth(r % e.jobs.len()).unwrap().clone())
    }

    pub fn must_cancel(&self, id: &str) {
        self.inner.lock().unwrap().must_cancel.insert(id.to_string());
    }

    pub fn violation(&self, v: String) {
        tracing::error!(violation = %v);
        self.inner.lock().unwrap().violations.push(v);
    }

    /// What to check: every dataset and job (`full`), or those never checked (datasets) or not
    /// yet seen finished (jobs) and a random sample of `sample` of the rest of each.
    fn chosen(&self, full: bool, sample: usize, rng: &mut impl rand::Rng) -> Chosen {
        let mut e = self.inner.lock().unwrap();
        let (mut datasets, mut seen) = (Vec::new(), Vec::new());
        for (id, (sha, _)) in &e.datasets {
            if full || !e.dataset_checked.contains(id) {
                datasets.push((id.clone(), sha.clone()));
            } else {
                seen.push((id.clone(), sha.clone()));
            }
        }
        for _ in 0..sample.min(seen.len()) {
            datasets.push(seen.swap_remove(rng.gen_range(0..seen.len())));
        }
        let (mut jobs, mut finished) = (Vec::new(), Vec::new());
        for (id, key) in &e.jobs {
            if full || !e.finished.contains_key(id) {
                jobs.push((id.clone(), key.clone()));
            } else {
                finished.push((id.clone(), key.clone()));
            }
        }
        for _ in 0..sample.min(finished.len()) {
            jobs.push(finished.swap_remove(rng.gen_range(0..finished.len())));
        }
        let ids: Vec<String> = datasets.iter().map(|(id, _)| id.clone()).collect();
        e.dataset_checked.extend(ids);
        (datasets, jobs)
    }

    /// The policy's answer for every state of its dataset (probabilities), as a string.
    async fn policy_answer(client: &Client, policy: &str, states: u64) -> anyhow::Result<Option<String>> {
        let body = json!({"states": (0..states).collect::<Vec<_>>(), "mode": "distribution"});
        let r = client.post_json(&format!("/v1/policies/{policy}/act"), &body).await?;
        Ok((r.status == 200).then(|| r.json()["probabilities"].to_string()))
    }

    /// Check the invariants against the server: every dataset and job when `full` (and the
    /// listing, for partial datasets), else the new ones and a sample of `sample` old ones;
    /// `last`: no job may be left unfinished. The load may go on meanwhile: what a client did
    /// since an entry was chosen is read from the ledger as it is when the answer is judged.
    pub async fn check(
        &self,
        client: &Client,
        full: bool,
        last: bool,
        sample: usize,
        seed: u64,
    ) -> anyhow::Result<Tally> {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let (datasets, jobs) = self.chosen(full || last, sample, &mut rng);
        for (id, sha) in &datasets {
            let r = client.get(&format!("/v1/datasets/{id}")).await?;
            let deleted = self.inner.lock().unwrap().deleted.contains(id);
            if deleted {
                if r.status != 404 {
                    self.violation(format!("deleted dataset {id} answers {}", r.status));
                }
            } else if r.status == 404 && self.was_delete_asked(id) {
                // Deleted by a request whose answer the kill cut, or one still in flight.
            } else if r.status != 200 || r.json()["sha256"].as_str() != Some(sha) {
                self.violation(format!(
                    "acknowledged dataset {id} lost or changed: {} {}",
                    r.status,
                    r.text()
                ));
            }
        }
        if full || last {
            let mut offset = 0;
            loop {
                let r = client.get(&format!("/v1/datasets?limit=100&offset={offset}")).await?;
                let page = r.json()["datasets"].as_array().cloned().unwrap_or_default();
                for d in &page {
                    let (id, sha) = (d["id"].as_str().unwrap_or(""), d["sha256"].as_str().unwrap_or(""));
                    let known = self.inner.lock().unwrap().datasets.contains_key(id);
                    if !known && !self.was_attempted(sha) {
                        self.violation(format!(
                            "dataset {id} is none of the bodies sent (partial?): sha256 {sha}"
                        ));
                    }
                }
                if page.len() < 100 {
                    break;
                }
                offset += 100;
            }
        }
        for (id, key) in &jobs {
            let r = client.get(&format!("/v1/jobs/{id}")).await?;
            if r.status != 200 {
                self.violation(format!("acknowledged job {id} answers {}", r.status));
                continue;
            }
            let j = r.json();
            let status = j["status"].as_str().unwrap_or("").to_string();
            let finished = !matches!(status.as_str(), "queued" | "running");
            if !finished {
                if last {
                    self.violation(format!("job {id} is still {status} after the last restart"));
                }
                continue;
            }
            let answer = match j["policy_id"].as_str() {
                Some(p) if status == "succeeded" => Self::policy_answer(client, p, key.states).await?,
                // A failed job's answer is its error code (a restart must not change it either).
                _ if status == "failed" => Some(j["error"]["code"].as_str().unwrap_or("").to_string()),
                _ => None,
            };
            if status == "failed" && matches!(answer.as_deref(), Some("internal" | "")) {
                self.violation(format!("job {id} failed with an internal error: {}", j["error"]));
            }
            if status == "succeeded" && answer.is_none() {
                self.violation(format!("succeeded job {id}: its policy does not answer"));
            }
            let interrupted = j["attempts"].as_i64().unwrap_or(0) >= 2;
            let first = {
                let mut e = self.inner.lock().unwrap();
                if e.must_cancel.contains(id) && status != "canceled" {
                    e.violations
                        .push(format!("job {id} ended {status} after a cancel answered 202"));
                }
                e.finished
                    .entry(id.clone())
                    .or_insert((status.clone(), answer.clone(), interrupted))
                    .clone()
            };
            if (&first.0, &first.1) != (&status, &answer) {
                self.violation(format!("job {id} changed after it finished: {:?} -> {status}", first.0));
            }
        }
        let e = self.inner.lock().unwrap();
        let mut tally = Tally {
            datasets_acknowledged: e.datasets.len(),
            datasets_deleted: e.deleted.len(),
            jobs_acknowledged: e.jobs.len(),
            ..Tally::default()
        };
        let mut answers: BTreeMap<&JobKey, Vec<&String>> = BTreeMap::new();
        for (id, (status, answer, interrupted)) in &e.finished {
            match status.as_str() {
                "succeeded" => {
                    tally.jobs_succeeded += 1;
                    tally.finished_after_interruption += usize::from(*interrupted);
                    if let (Some(a), Some(key)) = (answer, e.jobs.get(id)) {
                        answers.entry(key).or_default().push(a);
                    }
                }
                "canceled" => tally.jobs_canceled += 1,
                _ => {
                    tally.jobs_failed += 1;
                    let code = answer.clone().unwrap_or_default();
                    *tally.jobs_failed_by_code.entry(code).or_default() += 1;
                }
            }
        }
        let mut differ = 0;
        for same in answers.values() {
            for pair in same.windows(2) {
                tally.rerun_pairs_compared += 1;
                if pair[0] == pair[1] {
                    tally.rerun_pairs_identical += 1;
                } else {
                    differ += 1;
                }
            }
        }
        tally.violations = e.violations.clone();
        if differ > 0 {
            tally.violations.push(format!(
                "{differ} pairs of runs of the same dataset, params and seed differ"
            ));
        }
        drop(e);
        Ok(tally)
    }
}
