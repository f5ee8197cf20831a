//! The loop's doorbell: how the tick tells its consumer (the server's drain thread) that it
//! has pushed samples or events, so the consumer can sleep instead of polling.
//!
//! The consumer registers its own thread once and parks with a timeout; the tick rings,
//! which is `Thread::unpark`: an atomic swap, and a futex wake only when the consumer is
//! really parked. It never blocks, allocates or locks, so it is allowed on the tick
//! (checked by `tests/no_alloc.rs`). A ring before the consumer registers is a no-op: the
//! consumer's park timeout covers it.
//!
//! **Quiet.** The consumer says when nobody needs the idle arm's samples as they come (no
//! live viewer, no Zenoh subscriber, no camera): then an idle loop rings only every
//! [`QUIET_RING_TICKS`] ticks or when it has an event, and the consumer takes the idle samples
//! in batches: the drains of fifty idle gateways on one machine wake 50 times a second each
//! instead of 500 (the loops still tick at 500 Hz; ARCHITECTURE.md, "Scale"). Anything but
//! idle rings every tick.
//!
//! **Ringing.** The loop also says whether it rings at all now ([`Doorbell::ringing`]): an
//! unpaced run does not, so its consumer must poll instead of waiting for a ring.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::OnceLock;
use std::thread::Thread;

/// How often a quiet, idle loop rings: 10 ticks (20 ms at 500 Hz), a fifth of the shortest
/// heartbeat the gateway allows (100 ms): the consumer beats the heartbeat on every ring, so
/// it is fresh when a run starts and the heartbeat begins to count.
pub const QUIET_RING_TICKS: u64 = 10;

/// Shared between the loop (rings) and one consumer thread (waits).
#[derive(Debug, Default)]
pub struct Doorbell {
    consumer: OnceLock<Thread>,
    quiet: AtomicBool,
    /// False while the loop does not ring (an unpaced run, an unpaced backend).
    silent: AtomicBool,
    rings: AtomicU64,
}

impl Doorbell {
    /// Registers the calling thread as the one to wake. Only the first call counts; returns
    /// whether this one did.
    pub fn register_current(&self) -> bool {
        self.consumer.set(std::thread::current()).is_ok()
    }

    /// Wakes the consumer if it is parked (or makes its next park return at once).
    #[inline]
    pub fn ring(&self) {
        self.rings.fetch_add(1, Ordering::Relaxed);
        if let Some(t) = self.consumer.get() {
            t.unpark();
        }
    }

    /// Consumer side: nobody needs idle samples as they come (true), or someone does.
    pub fn set_quiet(&self, quiet: bool) {
        if self.quiet.load(Ordering::Relaxed) != quiet {
            self.quiet.store(quiet, Ordering::Relaxed);
        }
    }

    /// Loop side: whether it rings now (its backend is paced or external).
    #[inline]
    pub fn set_ringing(&self, ringing: bool) {
        if self.silent.load(Ordering::Relaxed) == ringing {
            self.silent.store(!ringing, Ordering::Relaxed);
        }
    }

    /// Consumer side: whether a ring will come; if not, poll.
    pub fn ringing(&self) -> bool {
        !self.silent.load(Ordering::Relaxed)
    }

    #[inline]
    pub fn is_quiet(&self) -> bool {
        self.quiet.load(Ordering::Relaxed)
    }

    /// Rings so far (for tests and figures).
    pub fn rings(&self) -> u64 {
        self.rings.load(Ordering::Relaxed)
    }

    /// Consumer side: sleeps until rung or `timeout` passes (spurious wake-ups possible).
    pub fn wait(&self, timeout: std::time::Duration) {
        std::thread::park_timeout(timeout);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::time::{Duration, Instant};

    #[test]
    fn a_ring_wakes_the_registered_consumer() {
        let bell = Arc::new(Doorbell::default());
        let (tx, rx) = std::sync::mpsc::channel();
        let b = bell.clone();
        let t = std::thread::spawn(move || {
            assert!(b.register_current());
            tx.send(()).unwrap();
            // Far longer than the test would wait: only a ring ends this early.
            let t0 = Instant::now();
            b.wait(Duration::from_secs(600));
            t0.elapsed()
        });
        rx.recv().unwrap();
        bell.ring();
        let waited = t.join().unwrap();
        assert!(waited < Duration::from_secs(600));
        assert!(!bell.register_current(), "only one consumer");
    }
}
