//! Experiment metrics (DESIGN.md section 2), computed from the samples.
//!
//! The tip angle is the simulator's ground truth where it exists and the observer's
//! estimate on a real rig.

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

/// Computes the metrics of a finished experiment whose reference ends at `target`.
pub fn compute(samples: &[Sample], target: f64) -> Metrics {
    if samples.is_empty() {
        return Metrics::default();
    }
    let has_truth = samples.iter().all(|s| s.theta_t.is_finite());
    let tip = |s: &Sample| if has_truth { s.theta_t } else { s.theta_t_est };
    let band = 0.02 * target.abs();
    let settling_time_s = if band > 0.0 {
        match samples.iter().rposition(|s| (tip(s) - target).abs() > band) {
            None => Some(0.0),
            Some(i) if i + 1 < samples.len() => Some(samples[i + 1].t),
            Some(_) => None,
        }
    } else {
        None
    };
    let overshoot_pct = if target != 0.0 {
        let past = samples.iter().map(|s| (tip(s) - target) * target.signum()).fold(0.0, f64::max);
        100.0 * past / target.abs()
    } else {
        0.0
    };
    let tail = |secs: f64| {
        let n = ((secs / TS).round() as usize).clamp(1, samples.len());
        &samples[samples.len() - n..]
    };
    let mean = |xs: &[Sample], f: &dyn Fn(&Sample) -> f64| xs.iter().map(f).sum::<f64>() / xs.len() as f64;
    let last_half = tail(0.5);
    let last_two = tail(2.0);
    let observer_error_rms_rad =
        has_truth.then(|| (mean(samples, &|s| (s.theta_t_est - s.theta_t).powi(2))).sqrt()).filter(|v| v.is_finite());
    Metrics {
        settling_time_s,
        overshoot_pct,
        steady_state_error_m_rad: mean(last_half, &|s| s.theta_m - target),
        steady_state_error_t_rad: mean(last_half, &|s| tip(s) - target),
        residual_vibration_rms_rad: mean(last_two, &|s| (tip(s) - target).powi(2)).sqrt(),
        peak_gamma_c_nm: samples.iter().map(|s| s.gamma_c.abs()).fold(0.0, f64::max),
        peak_voltage_v: samples.iter().map(|s| s.voltage.abs()).fold(0.0, f64::max),
        saturated_s: samples.iter().filter(|s| s.flags & flags::SATURATED != 0).count() as f64 * TS,
        observer_error_rms_rad,
    }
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
    }
}
