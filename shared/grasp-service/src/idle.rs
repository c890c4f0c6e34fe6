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
        let d = self.next_wait(t.wakes_on_arrival());
        if d.is_zero() {
            std::thread::yield_now();
        }
        t.wait(d)
    }

    /// How long this pause waits: the ceiling at once over a backend whose wait ends when a
    /// message arrives (spinning and short sleeps would only be wake-ups, each a context switch
    /// on a scorer's core: 13-16% of a zenoh cell's switches per job, BENCHMARKS.md "zenoh on
    /// one host"); else zero while spinning after work, then a sleep that
    /// doubles.
    fn next_wait(&mut self, wakes_on_arrival: bool) -> Duration {
        if wakes_on_arrival {
            return self.max_sleep;
        }
        if self.last_work.elapsed() < self.spin {
            return Duration::ZERO;
        }
        let d = self.sleep;
        self.sleep = (self.sleep * 2).min(self.max_sleep);
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const US: Duration = Duration::from_micros(1);

    #[test]
    fn it_spins_after_work_then_doubles_its_sleep_up_to_the_ceiling() {
        let mut idle = Idle::new(Duration::from_secs(3600), 100 * US, 500 * US);
        assert_eq!(idle.next_wait(false), Duration::ZERO, "just worked: spin");
        let mut idle = Idle::new(Duration::ZERO, 100 * US, 500 * US);
        let waits: Vec<Duration> = (0..5).map(|_| idle.next_wait(false)).collect();
        assert_eq!(waits, [100 * US, 200 * US, 400 * US, 500 * US, 500 * US]);
        idle.worked();
        assert_eq!(idle.next_wait(false), 100 * US, "work resets the sleep");
    }

    #[test]
    fn over_a_backend_that_wakes_on_arrival_it_waits_the_ceiling_at_once() {
        let mut idle = Idle::new(Duration::from_secs(3600), 100 * US, 500 * US);
        idle.worked();
        assert_eq!((idle.next_wait(true), idle.next_wait(true)), (500 * US, 500 * US));
    }
}
