//! The CPU side: a fixed pool of `FACESYNTH_WORKERS` threads for synthesis jobs, and the
//! global concurrency limit in front of it.
//!
//! The limit is a semaphore of `FACESYNTH_MAX_CONCURRENCY` permits taken with
//! `try_acquire`: a request that finds none is answered 503 at once, so nothing queues
//! beyond the permits, and the pool's queue never holds more than `permits - workers`
//! jobs. A job keeps its permit until it has finished, even if its request timed out
//! meanwhile, so the limit counts the CPU really in use.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;

use tokio::sync::{oneshot, OwnedSemaphorePermit, Semaphore};

/// What a job's thread reports: its value, or the message of the panic it raised.
pub type JobResult<T> = Result<T, String>;

pub struct Pool {
    threads: rayon::ThreadPool,
    permits: Arc<Semaphore>,
    max_concurrency: usize,
}

impl Pool {
    pub fn new(workers: usize, max_concurrency: usize) -> std::io::Result<Pool> {
        let threads = rayon::ThreadPoolBuilder::new()
            .num_threads(workers.max(1))
            .thread_name(|i| format!("facesynth-worker-{i}"))
            .build()
            .map_err(std::io::Error::other)?;
        Ok(Pool { threads, permits: Arc::new(Semaphore::new(max_concurrency.max(1))), max_concurrency })
    }

    /// A concurrency slot, or `None` when all are taken.
    pub fn try_permit(&self) -> Option<OwnedSemaphorePermit> {
        self.permits.clone().try_acquire_owned().ok()
    }

    pub fn busy(&self) -> usize {
        self.max_concurrency - self.permits.available_permits()
    }

    /// Runs `job` on a worker thread holding `permit`; a panic is caught and reported as
    /// `Err(message)` instead of unwinding into the pool.
    pub fn run<T, F>(&self, permit: OwnedSemaphorePermit, job: F) -> oneshot::Receiver<JobResult<T>>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let (tx, rx) = oneshot::channel();
        self.threads.spawn(move || {
            let result = catch_unwind(AssertUnwindSafe(job)).map_err(|payload| panic_message(&*payload));
            drop(permit);
            // The request may have timed out and gone: nobody to tell.
            let _ = tx.send(result);
        });
        rx
    }
}

pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn jobs_run_panics_are_caught_and_permits_bound_the_work() {
        let pool = Pool::new(1, 2).unwrap();
        let a = pool.try_permit().unwrap();
        let b = pool.try_permit().unwrap();
        assert!(pool.try_permit().is_none());
        assert_eq!(pool.busy(), 2);
        let ok = pool.run(a, || 6 * 7);
        let bad = pool.run(b, || -> i32 { panic!("boom") });
        assert_eq!(ok.await.unwrap(), Ok(42));
        assert_eq!(bad.await.unwrap(), Err("boom".to_string()));
        assert_eq!(pool.busy(), 0);
        assert!(pool.try_permit().is_some());
    }
}
