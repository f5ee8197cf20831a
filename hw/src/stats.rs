//! What the hardware backend tells the rest of the gateway, from the loop thread without a
//! lock: the link counters and the response-latency histogram, in atomics (relaxed stores
//! on the tick, relaxed loads by `/metrics` and the rig view).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use rig_proto::link::Counters;

/// Latency histogram buckets: 1 us each up to this many us; the last one takes the rest.
pub const LATENCY_BUCKETS: usize = 2000;

/// A hardware rig's link figures.
#[derive(Debug)]
pub struct HwStats {
    pub frames: AtomicU64,
    pub fresh: AtomicU64,
    pub lost: AtomicU64,
    pub late: AtomicU64,
    pub duplicated: AtomicU64,
    pub reordered: AtomicU64,
    pub corrupted: AtomicU64,
    pub stale_adc: AtomicU64,
    pub late_commands: AtomicU64,
    pub faults: AtomicU64,
    pub commands_sent: AtomicU64,
    pub send_errors: AtomicU64,
    /// The node is answering (a valid frame within the silence limit).
    pub online: AtomicBool,
    /// The node's last tick and time, us.
    pub node_tick: AtomicU64,
    pub node_time_us: AtomicU64,
    /// Frame received -> command sent, 1 us buckets.
    latency: Box<[AtomicU64]>,
}

/// A copy of [`HwStats`] at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HwSnapshot {
    pub link: Counters,
    pub commands_sent: u64,
    pub send_errors: u64,
    pub online: bool,
    pub node_tick: u64,
    pub node_time_us: u64,
    /// Response latency percentiles, us (None before the first command).
    pub latency_p50_us: Option<u32>,
    pub latency_p99_us: Option<u32>,
    pub latency_max_us: Option<u32>,
}

impl Default for HwStats {
    fn default() -> Self {
        Self {
            frames: AtomicU64::new(0),
            fresh: AtomicU64::new(0),
            lost: AtomicU64::new(0),
            late: AtomicU64::new(0),
            duplicated: AtomicU64::new(0),
            reordered: AtomicU64::new(0),
            corrupted: AtomicU64::new(0),
            stale_adc: AtomicU64::new(0),
            late_commands: AtomicU64::new(0),
            faults: AtomicU64::new(0),
            commands_sent: AtomicU64::new(0),
            send_errors: AtomicU64::new(0),
            online: AtomicBool::new(false),
            node_tick: AtomicU64::new(0),
            node_time_us: AtomicU64::new(0),
            latency: (0..LATENCY_BUCKETS).map(|_| AtomicU64::new(0)).collect(),
        }
    }
}

impl HwStats {
    /// Copies the monitor's counters (on the tick: stores only).
    pub fn publish(&self, c: &Counters) {
        let r = Ordering::Relaxed;
        self.frames.store(c.frames, r);
        self.fresh.store(c.fresh, r);
        self.lost.store(c.lost, r);
        self.late.store(c.late, r);
        self.duplicated.store(c.duplicated, r);
        self.reordered.store(c.reordered, r);
        self.corrupted.store(c.corrupted, r);
        self.stale_adc.store(c.stale_adc, r);
        self.late_commands.store(c.late_commands, r);
        self.faults.store(c.faults, r);
    }

    pub fn record_latency(&self, ns: u64) {
        let i = ((ns / 1000) as usize).min(LATENCY_BUCKETS - 1);
        self.latency[i].fetch_add(1, Ordering::Relaxed);
    }

    /// The latency histogram's counts (bucket i: [i, i+1) us).
    pub fn latency_counts(&self) -> Vec<u64> {
        self.latency.iter().map(|a| a.load(Ordering::Relaxed)).collect()
    }

    pub fn snapshot(&self) -> HwSnapshot {
        let r = Ordering::Relaxed;
        let counts = self.latency_counts();
        HwSnapshot {
            link: Counters {
                frames: self.frames.load(r),
                fresh: self.fresh.load(r),
                lost: self.lost.load(r),
                late: self.late.load(r),
                duplicated: self.duplicated.load(r),
                reordered: self.reordered.load(r),
                corrupted: self.corrupted.load(r),
                stale_adc: self.stale_adc.load(r),
                late_commands: self.late_commands.load(r),
                faults: self.faults.load(r),
            },
            commands_sent: self.commands_sent.load(r),
            send_errors: self.send_errors.load(r),
            online: self.online.load(r),
            node_tick: self.node_tick.load(r),
            node_time_us: self.node_time_us.load(r),
            latency_p50_us: percentile(&counts, 0.50),
            latency_p99_us: percentile(&counts, 0.99),
            latency_max_us: counts.iter().rposition(|&c| c > 0).map(|i| i as u32 + 1),
        }
    }
}

/// The upper edge of the bucket holding the `q` quantile, us.
pub fn percentile(counts: &[u64], q: f64) -> Option<u32> {
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return None;
    }
    let want = ((total as f64) * q).ceil().max(1.0) as u64;
    let mut acc = 0;
    for (i, &c) in counts.iter().enumerate() {
        acc += c;
        if acc >= want {
            return Some(i as u32 + 1);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_from_the_histogram() {
        let s = HwStats::default();
        assert_eq!(s.snapshot().latency_p50_us, None);
        for us in 0..100u64 {
            s.record_latency(us * 1000 + 500);
        }
        s.record_latency(10_000_000);
        let snap = s.snapshot();
        assert_eq!(snap.latency_p50_us, Some(51));
        assert_eq!(snap.latency_p99_us, Some(100));
        assert_eq!(snap.latency_max_us, Some(LATENCY_BUCKETS as u32));
    }
}
