//! What a run does when its Parquet writes fail (a full disk, an I/O error). The writer keeps
//! every row it could not write; the run stops taking new frames, goes on searching the ones it
//! holds, and retries the write with back-off. A disk that frees up within the retry window
//! loses nothing. After it, the run ends with the error, and `grasp run --resume` searches
//! again every frame whose rows are not on disk.

use std::time::{Duration, Instant};

/// First wait before a retry; it doubles up to [`MAX_BACKOFF`].
const FIRST_BACKOFF: Duration = Duration::from_millis(100);
const MAX_BACKOFF: Duration = Duration::from_secs(2);

/// A run whose writes are failing.
pub struct StoreStall {
    since: Instant,
    next_try: Instant,
    backoff: Duration,
    pub tries: u32,
    /// The latest failure.
    pub error: String,
}

impl StoreStall {
    pub fn new(error: String) -> Self {
        let now = Instant::now();
        StoreStall { since: now, next_try: now + FIRST_BACKOFF, backoff: FIRST_BACKOFF, tries: 1, error }
    }

    /// Whether the next retry is due.
    pub fn due(&self) -> bool {
        Instant::now() >= self.next_try
    }

    /// Another failed try: the wait before the next one doubles.
    pub fn failed_again(&mut self, error: String) {
        self.tries += 1;
        self.error = error;
        self.backoff = (self.backoff * 2).min(MAX_BACKOFF);
        self.next_try = Instant::now() + self.backoff;
    }

    /// How long the writes have been failing.
    pub fn stalled_for(&self) -> Duration {
        self.since.elapsed()
    }
}

/// What a retry step did.
pub enum Retry {
    /// The run's writes are not failing.
    Healthy,
    /// Still failing; the next try waits.
    Waiting,
    /// The held rows are on disk now.
    Recovered,
    /// The retry window passed: the run ended without these frames (in flight when it
    /// gave up), which the orchestrator must release.
    GaveUp(Vec<u64>),
}
