//! The threads one training job's independent pieces run on (a job's `threads` parameter):
//! a [`FoldMap`] that splits the pieces into contiguous runs, one per thread, on scoped threads
//! spawned for the call. The calling thread takes the first run. Results come back in item
//! order, so the algorithm combines them exactly as it would one after the other.
//!
//! Spawned threads inherit the caller's floating-point environment (POSIX `pthread_create`),
//! so the job's flushed subnormals (`rl::continuous::subnormals`) hold on them too.

use crate::rl::fold_map::FoldMap;

/// Up to `threads` threads per call (1: the calling thread alone).
#[derive(Debug, Clone, Copy)]
pub struct JobThreads {
    threads: usize,
}

impl JobThreads {
    pub fn new(threads: usize) -> JobThreads {
        JobThreads {
            threads: threads.max(1),
        }
    }
}

impl FoldMap for JobThreads {
    fn map<T: Send, R: Send>(&self, items: &mut [T], f: &(dyn Fn(&mut T) -> R + Sync)) -> Vec<R> {
        let threads = self.threads.min(items.len());
        if threads <= 1 {
            return items.iter_mut().map(f).collect();
        }
        // Runs of ceil(n / threads) items; the last ones may be shorter.
        let run = items.len().div_ceil(threads);
        std::thread::scope(|scope| {
            let mut runs = items.chunks_mut(run);
            let first = runs.next().expect("at least one item");
            let spawned: Vec<_> = runs
                .map(|chunk| scope.spawn(move || chunk.iter_mut().map(f).collect::<Vec<R>>()))
                .collect();
            let mut out: Vec<R> = first.iter_mut().map(f).collect();
            for handle in spawned {
                match handle.join() {
                    Ok(results) => out.extend(results),
                    Err(panic) => std::panic::resume_unwind(panic),
                }
            }
            out
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_item_order_for_every_thread_count() {
        for threads in 1..=6 {
            let mut items: Vec<u64> = (0..11).collect();
            let got = JobThreads::new(threads).map(&mut items, &|x| {
                *x += 100;
                *x * 2
            });
            let want: Vec<u64> = (0..11).map(|x| (x + 100) * 2).collect();
            assert_eq!(got, want, "{threads} threads");
            assert_eq!(items, (100..111).collect::<Vec<u64>>());
        }
    }

    #[test]
    fn the_work_runs_on_as_many_threads_as_asked() {
        use std::collections::HashSet;
        use std::sync::Mutex;
        let seen = Mutex::new(HashSet::new());
        let mut items = vec![(); 8];
        JobThreads::new(3).map(&mut items, &|_| {
            seen.lock().unwrap().insert(std::thread::current().id());
        });
        assert_eq!(seen.lock().unwrap().len(), 3);
    }
}
