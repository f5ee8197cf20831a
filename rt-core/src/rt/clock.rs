//! Time, injected: the loop asks a [`Clock`] for "now" and to sleep until a deadline, so
//! tests can step it by hand with a [`ManualClock`] and production uses CLOCK_MONOTONIC with
//! absolute-deadline `clock_nanosleep` (never a tokio timer).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Monotonic nanoseconds.
pub trait Clock: Send {
    fn now_ns(&self) -> u64;
    /// Blocks until `deadline_ns` (absolute); returns at once if it has passed.
    fn sleep_until(&self, deadline_ns: u64);
    /// Told by the loop thread, as it starts, whether it got the CPU it was to be pinned to.
    fn pinned(&mut self, _pinned: bool) {}
}

/// CLOCK_MONOTONIC with TIMER_ABSTIME sleeps.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until(&self, deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
            let rc =
                unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
            if rc != libc::EINTR {
                break;
            }
        }
    }
}

/// CLOCK_MONOTONIC, waking `spin_ns` before each deadline and spinning the rest of the way:
/// for a loop with a core of its own (`cpu = N`), where spinning costs nobody anything. An
/// idle core's wake-up is slow: a virtual CPU that halted must be scheduled again by its
/// host, a physical one must leave its idle state (measured on the project's VM,
/// BENCHMARKS.md, issue 30: cyclictest woke 19-22 us late on an idle core and 6-7 us on a
/// busy one). Waking early pays that cost before the deadline, not after it. The spin is
/// bounded by `spin_ns` (the sleep ends at most that long before the deadline); with
/// `spin_ns` 0, or on a loop thread that could not be pinned (its core would be shared), this
/// is [`MonotonicClock`].
#[derive(Debug, Clone, Copy, Default)]
pub struct SpinClock {
    spin_ns: u64,
}

impl SpinClock {
    pub fn new(spin_ns: u64) -> Self {
        Self { spin_ns }
    }
    /// The early wake in force.
    pub fn spin_ns(&self) -> u64 {
        self.spin_ns
    }
}

impl Clock for SpinClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn pinned(&mut self, pinned: bool) {
        if !pinned {
            self.spin_ns = 0;
        }
    }

    fn sleep_until(&self, deadline_ns: u64) {
        if self.spin_ns == 0 {
            return MonotonicClock.sleep_until(deadline_ns);
        }
        let early = deadline_ns.saturating_sub(self.spin_ns);
        if monotonic_ns() < early {
            MonotonicClock.sleep_until(early);
        }
        while monotonic_ns() < deadline_ns {
            std::hint::spin_loop();
        }
    }
}

/// Current CLOCK_MONOTONIC time in nanoseconds.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A clock that only moves when told to; `sleep_until` jumps to the deadline.
#[derive(Debug, Clone, Default)]
pub struct ManualClock(Arc<AtomicU64>);

impl ManualClock {
    pub fn new(start_ns: u64) -> Self {
        Self(Arc::new(AtomicU64::new(start_ns)))
    }
    pub fn set(&self, ns: u64) {
        self.0.store(ns, Ordering::SeqCst);
    }
    pub fn advance(&self, ns: u64) {
        self.0.fetch_add(ns, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.0.load(Ordering::SeqCst)
    }
    fn sleep_until(&self, deadline_ns: u64) {
        self.0.fetch_max(deadline_ns, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spinning_clock_never_returns_before_its_deadline() {
        for spin_ns in [0, 1_000, 200_000, 5_000_000] {
            let c = SpinClock::new(spin_ns);
            for ahead in [0u64, 50_000, 300_000, 2_000_000] {
                let d = monotonic_ns() + ahead;
                c.sleep_until(d);
                assert!(c.now_ns() >= d, "spin {spin_ns} ns, deadline {ahead} ns ahead");
            }
            // A deadline already past returns at once (no spin, no sleep that never ends).
            c.sleep_until(monotonic_ns().saturating_sub(1_000_000));
            c.sleep_until(0);
        }
        // A loop thread that was not pinned does not spin.
        let mut c = SpinClock::new(100_000);
        c.pinned(true);
        assert_eq!(c.spin_ns(), 100_000);
        c.pinned(false);
        assert_eq!(c.spin_ns(), 0);
    }
}
