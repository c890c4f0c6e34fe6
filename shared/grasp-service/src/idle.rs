//! An idle strategy that answers within microseconds while work flows but costs no CPU when
//! there is none.

use grasp_wire::{Stop, Transport};
use std::time::{Duration, Instant};

/// Spin (yielding the core) for a short window after the last useful work, then sleep in
/// `sleep` steps. Both phases notice SIGINT/SIGTERM through the transport.
pub struct Idle {
    last_work: Instant,
    spin: Duration,
    sleep: Duration,
}

impl Idle {
    pub fn new(spin: Duration, sleep: Duration) -> Self {
        Idle { last_work: Instant::now(), spin, sleep }
    }

    pub fn worked(&mut self) {
        self.last_work = Instant::now();
    }

    /// Call when a loop pass found nothing to do.
    pub fn pause(&mut self, t: &impl Transport) -> Result<(), Stop> {
        if self.last_work.elapsed() < self.spin {
            std::thread::yield_now();
            t.wait(Duration::ZERO)
        } else {
            t.wait(self.sleep)
        }
    }
}
