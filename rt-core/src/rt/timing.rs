//! Timing figures the loop keeps about itself: wake-up latency, period error, compute time
//! per tick, overruns and the longest overrun streak.
//!
//! Histograms are log-linear (8 buckets per octave, so a percentile is exact to within 12.5 %),
//! fixed-size and allocation-free: recording is an index computation and an increment.

/// Buckets: values < 8 ns one each, then 8 per octave up to 2^35 ns (34 s).
pub const BUCKETS: usize = 8 + 33 * 8;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Histogram {
    pub counts: [u32; BUCKETS],
    pub count: u64,
    pub min: u64,
    pub max: u64,
    pub sum: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self { counts: [0; BUCKETS], count: 0, min: u64::MAX, max: 0, sum: 0 }
    }
}

fn bucket(v: u64) -> usize {
    if v < 8 {
        return v as usize;
    }
    let e = 63 - v.leading_zeros() as usize; // floor(log2 v) >= 3
    let m = ((v >> (e - 3)) & 7) as usize;
    (8 + (e - 3) * 8 + m).min(BUCKETS - 1)
}

/// Upper bound (exclusive) of bucket `i`.
fn bucket_upper(i: usize) -> u64 {
    if i < 8 {
        return i as u64 + 1;
    }
    let e = (i - 8) / 8 + 3;
    let m = ((i - 8) % 8) as u64;
    (9 + m) << (e - 3)
}

impl Histogram {
    #[inline]
    pub fn record(&mut self, v: u64) {
        self.counts[bucket(v)] = self.counts[bucket(v)].saturating_add(1);
        self.count += 1;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.sum = self.sum.saturating_add(v);
    }

    /// The q-quantile (0..=1), as the upper bound of its bucket capped by the maximum.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0u64;
        for (i, c) in self.counts.iter().enumerate() {
            seen += u64::from(*c);
            if seen >= rank {
                return bucket_upper(i).min(self.max).max(self.min);
            }
        }
        self.max
    }

    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum as f64 / self.count as f64
        }
    }

    /// What was recorded since `before` (an earlier copy of this histogram). Min and max
    /// are bucket bounds; the sum is exact.
    pub fn since(&self, before: &Histogram) -> Histogram {
        let mut h = Histogram {
            count: self.count.saturating_sub(before.count),
            sum: self.sum.saturating_sub(before.sum),
            ..Histogram::default()
        };
        for (i, (a, b)) in self.counts.iter().zip(&before.counts).enumerate() {
            let c = a.saturating_sub(*b);
            h.counts[i] = c;
            if c > 0 {
                h.min = h.min.min(if i == 0 { 0 } else { bucket_upper(i - 1) }.max(self.min));
                h.max = h.max.max(bucket_upper(i).min(self.max));
            }
        }
        h
    }

    /// Values recorded in the buckets that end at or below `upper_ns` (a bucket bound gives
    /// the exact cumulative count of that bucket boundary; Prometheus' `le`).
    pub fn count_below(&self, upper_ns: u64) -> u64 {
        self.counts
            .iter()
            .enumerate()
            .take_while(|(i, _)| bucket_upper(*i) <= upper_ns)
            .map(|(_, c)| u64::from(*c))
            .sum()
    }

    /// Non-empty buckets as (lower bound ns, upper bound ns, count), for reports.
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64, u32)> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, c)| (if i == 0 { 0 } else { bucket_upper(i - 1) }, bucket_upper(i), *c))
    }
}

/// Summary of one distribution, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Summary {
    pub count: u64,
    pub min: u64,
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
    pub mean: f64,
}

impl From<&Histogram> for Summary {
    fn from(h: &Histogram) -> Self {
        Self {
            count: h.count,
            min: if h.count == 0 { 0 } else { h.min },
            p50: h.quantile(0.5),
            p99: h.quantile(0.99),
            p999: h.quantile(0.999),
            max: h.max,
            mean: h.mean(),
        }
    }
}

/// Everything the loop measures about its own timing.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TimingStats {
    /// The tick's start minus its deadline (paced ticks only): the wake-up's lateness, or,
    /// for a loop whose clock wakes early and spins (`SpinClock`), what is left of it.
    pub wake_latency: Histogram,
    /// |actual period - Ts| between consecutive paced wake-ups.
    pub period_error: Histogram,
    /// Time spent inside the tick.
    pub compute: Histogram,
    pub ticks: u64,
    pub overruns: u64,
    pub overrun_streak: u64,
    pub longest_streak: u64,
    /// Deadlines skipped over after overruns (no catch-up burst).
    pub skipped_deadlines: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cumulative_counts_at_power_of_two_bounds_are_exact() {
        let mut h = Histogram::default();
        for v in [1000u64, 1023, 1024, 1500, 1535, 1536, 4096, 1 << 20] {
            h.record(v);
        }
        // Powers of two and 1.5 x powers of two are bucket bounds: values below them count.
        assert_eq!(h.count_below(1024), 2);
        assert_eq!(h.count_below(1536), 5);
        assert_eq!(h.count_below(4096), 6);
        assert_eq!(h.count_below(1 << 21), 8);
    }

    #[test]
    fn quantiles_are_within_a_bucket() {
        let mut h = Histogram::default();
        for v in 1..=10_000u64 {
            h.record(v * 1000);
        }
        let p50 = h.quantile(0.5) as f64;
        let p99 = h.quantile(0.99) as f64;
        assert!((p50 / 5.0e6 - 1.0).abs() < 0.13, "p50 {p50}");
        assert!((p99 / 9.9e6 - 1.0).abs() < 0.13, "p99 {p99}");
        assert_eq!(h.quantile(1.0), 10_000_000);
        assert_eq!(h.min, 1000);
        for i in 0..BUCKETS - 1 {
            assert!(bucket_upper(i) <= bucket_upper(i + 1));
            assert_eq!(bucket(bucket_upper(i) - 1), i.min(BUCKETS - 1), "bucket {i}");
        }
    }
}
