//! An idle strategy that answers within microseconds while work flows but costs almost no CPU
//! when there is none: spin (yielding the core) for a short window after the last useful work,
//! then sleep, doubling the sleep up to a ceiling. Both phases notice SIGINT/SIGTERM through
//! the transport.
//!
//! Why the back-off matters: on a small machine every wake-up of an idle service lands on a
//! core that a scorer's libtorch threads are using, and a preempted OpenMP thread stalls the
//! whole forward pass at its next barrier. Five services polling every 200 us measurably slowed
//! a single scorer; sleeping longer while idle removes that.

use grasp_wire::{Stop, Transport};
use std::time::{Duration, Instant};

pub struct Idle {
    last_work: Instant,
    spin: Duration,
    min_sleep: Duration,
    max_sleep: Duration,
    sleep: Duration,
}

impl Idle {
    pub fn new(spin: Duration, min_sleep: Duration, max_sleep: Duration) -> Self {
        Idle { last_work: Instant::now(), spin, min_sleep, max_sleep: max_sleep.max(min_sleep), sleep: min_sleep }
    }

    pub fn worked(&mut self) {
        self.last_work = Instant::now();
        self.sleep = self.min_sleep;
    }

    /// Call when a loop pass found nothing to do.
    pub fn pause(&mut self, t: &impl Transport) -> Result<(), Stop> {
        if self.last_work.elapsed() < self.spin {
            std::thread::yield_now();
            return t.wait(Duration::ZERO);
        }
        let d = self.sleep;
        self.sleep = (self.sleep * 2).min(self.max_sleep);
        t.wait(d)
    }
}
