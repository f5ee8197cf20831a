//! The digital twin of a run on a real rig: what the simulated arm predicts for the same
//! request, and how far the measurement is from it.
//!
//! The twin runs *open loop*: the headless runner (the same [`rt_core::experiment::Pipeline`]
//! as the loop) closes its own loop around the simulated arm with the request's gains,
//! trajectory, payload, plant and seed; it is not fed the measured angles, so its error says
//! how well the model predicts the arm, not how well it tracks it. A real rig starts from
//! wherever its joint is and its trajectory is relative to that; the simulated arm starts at
//! 0, and the plant is shift-invariant in the joint angle, so the prediction's angles are
//! shifted by the start angle instead. The prediction covers the ticks the real run recorded
//! (a run that faulted is compared up to its fault).
//!
//! Pure computation; the scheduler runs it on a blocking thread after the run and stores
//! the result with the record's end (see `scheduler.rs`).

use rt_core::error::ParamError;
use rt_core::experiment::ExperimentSpec;
use rt_core::metrics::Accumulator;
use rt_core::runner::run_with;
use rt_core::sample::Sample;

use crate::dto::{MetricsDto, TwinDto, TwinErrorDto};

/// The twin's mode in this version (the record says which one made it).
pub const MODE: &str = "open-loop";

/// The twin's prediction of the first `n` ticks of `spec`, shifted to start angle `offset`.
pub fn predict(spec: &ExperimentSpec, offset: f64, n: u64) -> Result<Vec<Sample>, ParamError> {
    let n = n.min(spec.ticks());
    let mut out = Vec::with_capacity(n as usize);
    run_with(spec, |s| {
        let mut s = *s;
        for v in [&mut s.theta_t_ref, &mut s.theta_m_ref, &mut s.theta_m, &mut s.theta_t, &mut s.theta_t_est] {
            *v += offset;
        }
        out.push(s);
        (out.len() as u64) < n
    })?;
    Ok(out)
}

/// Squared-error sums over the compared ticks, plus both sides' metrics.
#[derive(Debug, Clone)]
pub struct Compare {
    n: u64,
    theta_m_sq: f64,
    theta_m_max: f64,
    theta_t_est_sq: f64,
    gamma_c_sq: f64,
    voltage_sq: f64,
    measured: Accumulator,
    predicted: Accumulator,
}

impl Compare {
    /// `target`: where the trajectory ends, in absolute joint angle (target + offset).
    pub fn new(target: f64) -> Self {
        Self {
            n: 0,
            theta_m_sq: 0.0,
            theta_m_max: 0.0,
            theta_t_est_sq: 0.0,
            gamma_c_sq: 0.0,
            voltage_sq: 0.0,
            measured: Accumulator::new(target),
            predicted: Accumulator::new(target),
        }
    }

    /// One tick: the measured sample and the twin's at the same `seq`.
    pub fn push(&mut self, measured: &Sample, twin: &Sample) {
        debug_assert_eq!(measured.seq, twin.seq);
        let d = |a: f64, b: f64| if a.is_finite() && b.is_finite() { a - b } else { 0.0 };
        let dm = d(measured.theta_m, twin.theta_m);
        self.theta_m_sq += dm * dm;
        self.theta_m_max = self.theta_m_max.max(dm.abs());
        self.theta_t_est_sq += d(measured.theta_t_est, twin.theta_t_est).powi(2);
        self.gamma_c_sq += d(measured.gamma_c, twin.gamma_c).powi(2);
        self.voltage_sq += d(measured.voltage, twin.voltage).powi(2);
        self.measured.push(measured);
        self.predicted.push(twin);
        self.n += 1;
    }

    /// The summary stored in the record.
    pub fn finish(&self, offset: f64, samples: u64) -> TwinDto {
        let rms = |sq: f64| if self.n == 0 { 0.0 } else { (sq / self.n as f64).sqrt() };
        let (m, p) = (self.measured.finish(), self.predicted.finish());
        let error = TwinErrorDto {
            samples: self.n,
            theta_m_rms_rad: rms(self.theta_m_sq),
            theta_m_max_rad: self.theta_m_max,
            theta_t_est_rms_rad: rms(self.theta_t_est_sq),
            gamma_c_rms_nm: rms(self.gamma_c_sq),
            voltage_rms_v: rms(self.voltage_sq),
            overshoot_delta_pct: m.overshoot_pct - p.overshoot_pct,
            settling_time_delta_s: m.settling_time_s.zip(p.settling_time_s).map(|(a, b)| a - b),
        };
        TwinDto { mode: MODE.into(), offset_rad: offset, samples, metrics: MetricsDto::from(p), error }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::runner::run_experiment;

    fn spec() -> ExperimentSpec {
        ExperimentSpec { duration_s: 2.0, ..ExperimentSpec::default() }
    }

    #[test]
    fn the_twin_of_a_simulated_run_is_that_run_shifted() {
        let run = run_experiment(&spec()).unwrap();
        let twin = predict(&spec(), 0.25, 700).unwrap();
        assert_eq!(twin.len(), 700);
        for (a, b) in run.samples.iter().zip(&twin) {
            assert_eq!(a.seq, b.seq);
            assert_eq!(a.theta_m + 0.25, b.theta_m);
            assert_eq!(a.theta_t_est + 0.25, b.theta_t_est);
            assert_eq!(a.gamma_c, b.gamma_c);
            assert_eq!(a.voltage, b.voltage);
        }
    }

    #[test]
    fn a_prediction_never_runs_past_the_experiment() {
        assert_eq!(predict(&spec(), 0.0, 1_000_000).unwrap().len() as u64, spec().ticks());
    }

    #[test]
    fn a_run_against_its_own_twin_has_no_error_and_a_shifted_one_has_exactly_the_shift() {
        // The paper's 5 s record: long enough to settle.
        let s = ExperimentSpec::default();
        let twin = predict(&s, 0.0, s.ticks()).unwrap();
        let mut same = Compare::new(s.trajectory.target());
        let mut off = Compare::new(s.trajectory.target());
        for t in &twin {
            same.push(t, t);
            let mut m = *t;
            m.theta_m += 0.01;
            m.gamma_c -= 0.002;
            off.push(&m, t);
        }
        let e = same.finish(0.0, twin.len() as u64).error;
        assert_eq!((e.samples, e.theta_m_rms_rad, e.gamma_c_rms_nm, e.overshoot_delta_pct), (s.ticks(), 0.0, 0.0, 0.0));
        assert_eq!(e.settling_time_delta_s, Some(0.0));
        let e = off.finish(0.0, twin.len() as u64).error;
        assert!((e.theta_m_rms_rad - 0.01).abs() < 1e-12 && (e.theta_m_max_rad - 0.01).abs() < 1e-12, "{e:?}");
        assert!((e.gamma_c_rms_nm - 0.002).abs() < 1e-12, "{e:?}");
        assert_eq!(e.theta_t_est_rms_rad, 0.0);
    }

    #[test]
    fn a_missing_measurement_is_not_counted_as_an_error() {
        let s = spec();
        let twin = predict(&s, 0.0, 10).unwrap();
        let mut c = Compare::new(s.trajectory.target());
        for t in &twin {
            let m = Sample { theta_t_est: f64::NAN, ..*t };
            c.push(&m, t);
        }
        assert_eq!(c.finish(0.0, 10).error.theta_t_est_rms_rad, 0.0);
    }
}
