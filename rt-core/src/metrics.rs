//! Experiment metrics (the `MetricsDto` of the OpenAPI document), computed from the samples.
//!
//! The tip angle is the simulator's ground truth where it exists and the observer's
//! estimate on a real rig. [`Accumulator`] computes them in one pass with constant memory
//! (a ring of the last 2 s), so a 600 s record never has to be held to be scored.

use crate::params::TS;
use crate::sample::{flags, Sample};

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Metrics {
    /// Time after which |theta_t - target| stays within 2 % of |target|; None if never.
    pub settling_time_s: Option<f64>,
    /// Largest excursion of theta_t past the target, % of |target| (>= 0).
    pub overshoot_pct: f64,
    /// Mean of theta_m - target over the last 0.5 s.
    pub steady_state_error_m_rad: f64,
    /// Mean of theta_t - target over the last 0.5 s.
    pub steady_state_error_t_rad: f64,
    /// RMS of theta_t - target over the last 2 s.
    pub residual_vibration_rms_rad: f64,
    pub peak_gamma_c_nm: f64,
    pub peak_voltage_v: f64,
    /// Time the amplifier was saturated, s.
    pub saturated_s: f64,
    /// RMS of theta_t_est - theta_t over the experiment (simulated rigs only).
    pub observer_error_rms_rad: Option<f64>,
}

/// Ticks in the last 2 s and the last 0.5 s.
const TAIL_2S: usize = 1000;
const TAIL_HALF: usize = 250;

/// Per tip signal (ground truth, estimate): what the metrics need of it.
#[derive(Debug, Clone, Copy, Default)]
struct Tip {
    /// Time of the sample after the last one outside the 2 % band; None if the last was outside.
    settled_at: Option<f64>,
    ever_outside: bool,
    past: f64,
}

/// One-pass metrics.
#[derive(Debug, Clone)]
pub struct Accumulator {
    target: f64,
    band: f64,
    n: u64,
    truth: Tip,
    est: Tip,
    has_truth: bool,
    obs_sq: f64,
    peak_gamma: f64,
    peak_v: f64,
    saturated: u64,
    /// Ring of the last 2 s: (theta_m, theta_t, theta_t_est).
    tail: Vec<(f64, f64, f64)>,
    head: usize,
}

impl Accumulator {
    /// For a reference that ends at `target`.
    pub fn new(target: f64) -> Self {
        Self {
            target,
            band: 0.02 * target.abs(),
            n: 0,
            truth: Tip::default(),
            est: Tip::default(),
            has_truth: true,
            obs_sq: 0.0,
            peak_gamma: 0.0,
            peak_v: 0.0,
            saturated: 0,
            tail: Vec::with_capacity(TAIL_2S),
            head: 0,
        }
    }

    fn tip(&self, t: &mut Tip, v: f64, time: f64) {
        if (v - self.target).abs() > self.band {
            t.ever_outside = true;
            t.settled_at = None;
        } else if t.settled_at.is_none() {
            t.settled_at = Some(time);
        }
        if self.target != 0.0 {
            t.past = t.past.max((v - self.target) * self.target.signum());
        }
    }

    pub fn push(&mut self, s: &Sample) {
        let mut truth = self.truth;
        let mut est = self.est;
        if s.theta_t.is_finite() {
            self.tip(&mut truth, s.theta_t, s.t);
            self.obs_sq += (s.theta_t_est - s.theta_t).powi(2);
        } else {
            self.has_truth = false;
        }
        self.tip(&mut est, s.theta_t_est, s.t);
        self.truth = truth;
        self.est = est;
        self.peak_gamma = self.peak_gamma.max(s.gamma_c.abs());
        self.peak_v = self.peak_v.max(s.voltage.abs());
        self.saturated += u64::from(s.flags & flags::SATURATED != 0);
        let row = (s.theta_m, s.theta_t, s.theta_t_est);
        if self.tail.len() < TAIL_2S {
            self.tail.push(row);
        } else {
            self.tail[self.head] = row;
            self.head = (self.head + 1) % TAIL_2S;
        }
        self.n += 1;
    }

    pub fn finish(&self) -> Metrics {
        if self.n == 0 {
            return Metrics::default();
        }
        let tip = if self.has_truth { &self.truth } else { &self.est };
        let settling_time_s = if self.band > 0.0 {
            if tip.ever_outside {
                tip.settled_at
            } else {
                Some(0.0)
            }
        } else {
            None
        };
        let overshoot_pct = if self.target != 0.0 { 100.0 * tip.past / self.target.abs() } else { 0.0 };
        // The ring in time order.
        let ordered = || self.tail[self.head..].iter().chain(&self.tail[..self.head]);
        let len = self.tail.len();
        let half = TAIL_HALF.min(len);
        let pick = |r: &(f64, f64, f64)| if self.has_truth { r.1 } else { r.2 };
        let (mut em, mut et) = (0.0, 0.0);
        for r in ordered().skip(len - half) {
            em += r.0 - self.target;
            et += pick(r) - self.target;
        }
        let rms = (ordered().map(|r| (pick(r) - self.target).powi(2)).sum::<f64>() / len as f64).sqrt();
        let observer_error_rms_rad =
            if self.has_truth { Some((self.obs_sq / self.n as f64).sqrt()).filter(|v| v.is_finite()) } else { None };
        Metrics {
            settling_time_s,
            overshoot_pct,
            steady_state_error_m_rad: em / half as f64,
            steady_state_error_t_rad: et / half as f64,
            residual_vibration_rms_rad: rms,
            peak_gamma_c_nm: self.peak_gamma,
            peak_voltage_v: self.peak_v,
            saturated_s: self.saturated as f64 * TS,
            observer_error_rms_rad,
        }
    }
}

/// Computes the metrics of a finished experiment whose reference ends at `target`.
pub fn compute(samples: &[Sample], target: f64) -> Metrics {
    let mut a = Accumulator::new(target);
    for s in samples {
        a.push(s);
    }
    a.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize, f: impl Fn(f64) -> f64) -> Vec<Sample> {
        (0..n)
            .map(|k| {
                let t = k as f64 * TS;
                Sample { t, seq: k as u64, theta_t: f(t), theta_m: f(t), theta_t_est: f(t), ..Sample::default() }
            })
            .collect()
    }

    #[test]
    fn settling_overshoot_and_errors_of_a_known_response() {
        // Overshoots to 1.1 at t = 1, then sits at 1.001 from t = 2 on.
        let s = ramp(2500, |t| {
            if t < 1.0 {
                1.1 * t
            } else if t < 2.0 {
                1.1 - 0.099 * (t - 1.0)
            } else {
                1.001
            }
        });
        let m = compute(&s, 1.0);
        let ts = m.settling_time_s.unwrap();
        // 1.1 - 0.099 (t - 1) = 1.02 at t = 1.808.
        assert!((ts - 1.808).abs() < 0.003, "settling {ts}");
        assert!((m.overshoot_pct - 10.0).abs() < 0.05);
        assert!((m.steady_state_error_t_rad - 0.001).abs() < 1e-12);
        assert!((m.residual_vibration_rms_rad - 0.001).abs() < 1e-9);
        assert_eq!(m.observer_error_rms_rad, Some(0.0));
        // Never inside the band at the end -> None.
        assert_eq!(compute(&ramp(100, |_| 0.5), 1.0).settling_time_s, None);
        // Inside from the start -> 0.
        assert_eq!(compute(&ramp(100, |_| 1.0), 1.0).settling_time_s, Some(0.0));
    }

    #[test]
    fn a_real_rig_scores_the_estimate() {
        let mut s = ramp(3000, |t| (t / 2.0).min(1.0));
        for x in &mut s {
            x.theta_t = f64::NAN;
        }
        let m = compute(&s, 1.0);
        assert_eq!(m.observer_error_rms_rad, None);
        assert!(m.settling_time_s.unwrap() > 1.9);
        assert!(m.residual_vibration_rms_rad < 1e-12);
    }
}
