//! The identification experiment the gateway designs, and the identification of its record.
//!
//! **Design.** A periodic multisine on the tip reference under the IRC loop with the given
//! gains: the loop damps the link, so the transient of the start dies out within the fade-in
//! (under PD alone the first mode rings for minutes: 1/(zeta omega) is about 60 s at
//! 0.3 kg), while G2 = Gamma_c/theta_m, a property of the link alone, is measured all the
//! same (theta_m and Gamma_c are both measured; the periodic average is consistent in a
//! closed loop). Its lines are every harmonic near the modes the model predicts for the
//! payload and a sparse logarithmic set between, in [f1 / 2, min(1.3 f3, 0.8 f4)]. Its
//! amplitude is the largest that keeps the simulated record within 40 % of the amplifier's
//! range and 30 % of the link-overload and velocity limits (found by simulating the fade-in
//! and two periods on the model), at most 0.01 rad RMS. Three lengths trade time for
//! certainty: `quick` (6 periods of 20 s), `standard` (6 of 40 s), `thorough` (10 of 50 s).
//!
//! **Identification.** The periodic FRF ([`super::periodic`]) with its variance; the weighted
//! fit ([`super::identify::fit_weighted`]) for 1 to `max_modes` modes, the order chosen as
//! the smallest whose normalised misfit is within 10 % of the best (more modes explain
//! nothing more); each mode's frequency and damping with a confidence interval from the
//! jackknife over the periods (leave one period out, refit from the fitted poles; Student's
//! t with P - 1 degrees of freedom), widened by the method's own floor (0.01 % in frequency,
//! 2 % in damping: what the fit is off by on the simulated arm with the noise averaged away,
//! from the simulation's discretisation; a real rig adds its own); and a verdict, reliable
//! or not, with each reason and what to do about it.

use super::identify::{fit_weighted, FittedMode, ModalFit, Sensor, MAX_FIT_MODES};
use super::periodic::{periodic_frf, PeriodicFrf, Spectra};
use crate::controller::ControllerKind;
use crate::error::ParamError;
use crate::experiment::ExperimentSpec;
use crate::model::ModalModel;
use crate::params::TS;
use crate::rt::safety::SafetyLimits;
use crate::runner::run_with;
use crate::trajectory::{TrajectorySpec, MAX_FOCUS};

/// How long the designed experiment runs, for how certain a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quality {
    Quick,
    Standard,
    Thorough,
}

impl Quality {
    pub const ALL: [Quality; 3] = [Quality::Quick, Quality::Standard, Quality::Thorough];
    pub fn as_str(self) -> &'static str {
        match self {
            Quality::Quick => "quick",
            Quality::Standard => "standard",
            Quality::Thorough => "thorough",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|q| q.as_str() == s)
    }
    /// (period s, periods, fade-in s).
    pub fn plan(self) -> (f64, usize, f64) {
        match self {
            Quality::Quick => (20.0, 6, 10.0),
            Quality::Standard => (40.0, 6, 20.0),
            Quality::Thorough => (50.0, 10, 20.0),
        }
    }
    /// What the record gives, stated before it runs (measured on the simulated arm, 16 seeds
    /// at 0, 0.15 and 0.3 kg: rt-core/tests/identify_multisine.rs and BENCHMARKS.md).
    pub fn promise(self) -> &'static str {
        match self {
            Quality::Quick => {
                "about 2 min on the rig (a batch simulation takes about a second); with the paper's gains, frequencies \
                 to about 0.1 %, damping to about 15 %"
            }
            Quality::Standard => {
                "about 4.5 min on the rig (a batch simulation takes a second or two); with the paper's gains, \
                 frequencies to about 0.05 %, damping to about 10 %"
            }
            Quality::Thorough => {
                "about 9 min on the rig (a batch simulation takes a few seconds); with the paper's gains, frequencies \
                 to about 0.03 %, damping to about 5 %"
            }
        }
    }
}

/// Largest RMS of the designed multisine, rad.
pub const MAX_RMS_RAD: f64 = 0.01;
/// The share of each limit the designed record may reach.
pub const VOLTAGE_SHARE: f64 = 0.4;
pub const LIMIT_SHARE: f64 = 0.3;

/// A designed identification experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    pub trajectory: TrajectorySpec,
    pub duration_s: f64,
    pub periods: usize,
    /// The excited lines, and the resolution they have.
    pub lines: usize,
    pub resolution_hz: f64,
    /// The modes the model predicts (Hz), which the lines concentrate on.
    pub predicted_hz: Vec<f64>,
}

/// The band and lines for `model`'s modes, at a trial amplitude; the caller scales it.
pub fn plan(model: &ModalModel, quality: Quality, rms_rad: f64) -> Result<Design, ParamError> {
    let f: Vec<f64> = model.modes.iter().map(|m| m.frequency_hz()).collect();
    if f.len() < 3 {
        return Err(ParamError::new("payload", "the model has fewer than three modes to identify"));
    }
    let (period_s, periods, settle_s) = quality.plan();
    let hi = if f.len() > 3 { (1.3 * f[2]).min(0.8 * f[3]) } else { 1.3 * f[2] };
    let lo = 0.5 * f[0];
    let mut focus = [0.0; MAX_FOCUS];
    focus[..3].copy_from_slice(&f[..3]);
    let trajectory =
        TrajectorySpec::Multisine { rms_rad, f_lo_hz: lo, f_hi_hz: hi, period_s, settle_s, focus_hz: focus };
    trajectory.validate()?;
    let lines = crate::trajectory::multisine_lines(lo, hi, period_s, &focus).len();
    Ok(Design {
        trajectory,
        duration_s: settle_s + periods as f64 * period_s,
        periods,
        lines,
        resolution_hz: 1.0 / period_s,
        predicted_hz: f[..3].to_vec(),
    })
}

/// Designs the identification experiment for `base` (its payload, plant, gains and seed):
/// the lines for the model's modes, the IRC loop, and the amplitude found by simulating the
/// fade-in and two periods at a trial amplitude (peaks scale with it: the loop is linear well
/// inside the limits).
pub fn design(
    base: &ExperimentSpec,
    quality: Quality,
    limits: &SafetyLimits,
) -> Result<(ExperimentSpec, Design), ParamError> {
    const TRIAL_RMS: f64 = 0.005;
    let model = base.model();
    let trial = plan(&model, quality, TRIAL_RMS)?;
    let (period_s, _, settle_s) = quality.plan();
    let spec = ExperimentSpec {
        controller: ControllerKind::Irc,
        trajectory: trial.trajectory,
        // The fade-in and two periods: the shortest record a multisine may have.
        duration_s: settle_s + 2.0 * period_s,
        ..base.clone()
    };
    let (mut v, mut g, mut w, mut last) = (0.0f64, 0.0f64, 0.0f64, None::<f64>);
    run_with(&spec, |s| {
        v = v.max(s.voltage.abs());
        g = g.max(s.gamma_c.abs());
        if let Some(l) = last {
            w = w.max((s.theta_m - l).abs() / TS);
        }
        last = Some(s.theta_m);
        true
    })?;
    let rms = scale_amplitude(TRIAL_RMS, [v, g, w], [limits.v_max, limits.gamma_limit_nm, limits.velocity_limit_rad_s]);
    let d = plan(&model, quality, rms)?;
    let spec = ExperimentSpec { trajectory: d.trajectory, duration_s: d.duration_s, ..spec };
    spec.validate()?;
    Ok((spec, d))
}

/// The amplitude that keeps a record of peaks `v_pk` V, `gamma_pk` N m and `w_pk` rad/s at
/// `rms_rad` within the shares of the limits.
pub fn scale_amplitude(rms_rad: f64, peaks: [f64; 3], limits: [f64; 3]) -> f64 {
    let shares = [VOLTAGE_SHARE, LIMIT_SHARE, LIMIT_SHARE];
    let k = peaks
        .iter()
        .zip(limits)
        .zip(shares)
        .filter(|((p, _), _)| **p > 0.0)
        .map(|((p, l), s)| s * l / p)
        .fold(f64::INFINITY, f64::min);
    (rms_rad * k).min(MAX_RMS_RAD)
}

/// Why a model is not to be trusted, and what to do.
#[derive(Debug, Clone, PartialEq)]
pub struct Reason {
    /// A stable code: `too-few-periods`, `low-snr`, `uncertain`, `not-settled`, `saturated`,
    /// `outside-band`, `mode-missing`, `misfit`, `unresolved-damping`, `low-coherence`.
    pub code: &'static str,
    /// The mode it concerns (1-based), if one.
    pub mode: Option<usize>,
    pub message: String,
    pub advice: String,
}

/// A mode with its confidence intervals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeEstimate {
    pub mode: FittedMode,
    /// Confidence intervals at `level`: frequency (Hz) and damping ratio.
    pub frequency_ci_hz: [f64; 2],
    pub damping_ci: [f64; 2],
    /// Median SNR (power) of the lines within +-12 % of the mode.
    pub snr: f64,
}

/// An identified model with its uncertainty and verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    pub fit: ModalFit,
    pub modes: Vec<ModeEstimate>,
    pub level: f64,
    /// Normalised misfit of the chosen order, and of every order tried (1..).
    pub misfit: f64,
    pub misfit_by_order: Vec<f64>,
    pub periods: usize,
    /// The output's power at the lines not excited over the excited lines' (the noise and
    /// the non-linearities the excitation stands above).
    pub noise_floor: f64,
    pub reliable: bool,
    pub reasons: Vec<Reason>,
}

/// What the record itself says about its quality, beside the spectra.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RecordFacts {
    /// Seconds the voltage spent at the amplifier's limit.
    pub saturated_s: f64,
}

/// Thresholds of the verdict.
const MIN_PERIODS: usize = 4;
const MIN_SNR: f64 = 100.0; // 20 dB
const MAX_DRIFT: f64 = 4.0;
const MAX_MISFIT: f64 = 10.0;
const MAX_F_HALF: f64 = 0.01; // of the frequency
const MAX_Z_HALF: f64 = 0.25; // of the damping ratio
/// The method's floor, relative: added in quadrature to the statistical half-widths.
pub const FLOOR_F: f64 = 1e-4;
pub const FLOOR_Z: f64 = 0.02;

/// Identifies the arm from the per-period spectra of a periodic record.
pub fn identify(
    spectra: &Spectra,
    band_hz: [f64; 2],
    sensor: &Sensor,
    max_modes: usize,
    predicted_hz: &[f64],
    facts: RecordFacts,
) -> Result<Identification, ParamError> {
    if !(1..=MAX_FIT_MODES).contains(&max_modes) {
        return Err(ParamError::new("modes", format!("must be an integer in [1, {MAX_FIT_MODES}], got {max_modes}")));
    }
    let frf = periodic_frf(spectra);
    let sd = |f: &PeriodicFrf| f.var_h.iter().map(|v| v.sqrt()).collect::<Vec<f64>>();
    let all_sd = sd(&frf);
    // Every order, then the smallest within 10 % of the best.
    let mut fits = Vec::new();
    for n in 1..=max_modes {
        match fit_weighted(&frf.frequency_hz, &frf.h, &all_sd, band_hz, n, sensor, None) {
            Ok(f) => fits.push(f),
            Err(e) if fits.is_empty() => return Err(e),
            Err(_) => break,
        }
    }
    let misfit_by_order: Vec<f64> = fits.iter().map(|f| f.misfit).collect();
    let best = misfit_by_order.iter().copied().fold(f64::INFINITY, f64::min);
    let pick = misfit_by_order.iter().position(|&m| m <= 1.1 * best).unwrap_or(0);
    let chosen = fits.swap_remove(pick);
    let n = chosen.fit.modes.len();

    // Jackknife over the periods.
    let p = spectra.u.len();
    let mut samples: Vec<Vec<(f64, f64)>> = vec![Vec::with_capacity(p); n];
    for leave in 0..p {
        let keep: Vec<usize> = (0..p).filter(|&i| i != leave).collect();
        let f = PeriodicFrf::resample(spectra, &keep);
        if let Ok(w) = fit_weighted(&f.frequency_hz, &f.h, &sd(&f), band_hz, n, sensor, Some(&chosen.poles)) {
            for (i, m) in chosen.fit.modes.iter().enumerate() {
                // The refit's mode nearest this one.
                if let Some(x) =
                    w.fit.modes.iter().min_by(|a, b| (a.omega - m.omega).abs().total_cmp(&(b.omega - m.omega).abs()))
                {
                    samples[i].push((x.frequency_hz(), x.zeta));
                }
            }
        }
    }
    let t = student_t_975(p.saturating_sub(1).max(1));
    let modes: Vec<ModeEstimate> = chosen
        .fit
        .modes
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let (f0, z0) = (m.frequency_hz(), m.zeta);
            let (hf, hz) = jackknife_half(&samples[i], p, t);
            let (hf, hz) = (hf.hypot(FLOOR_F * f0), hz.hypot(FLOOR_Z * z0.abs()));
            let snr = median(
                frf.frequency_hz
                    .iter()
                    .zip(&frf.snr)
                    .filter(|(f, _)| (**f - f0).abs() <= 0.12 * f0)
                    .map(|(_, s)| *s)
                    .collect(),
            );
            ModeEstimate { mode: *m, frequency_ci_hz: [f0 - hf, f0 + hf], damping_ci: [z0 - hz, z0 + hz], snr }
        })
        .collect();

    let mut reasons = Vec::new();
    let mut why = |code: &'static str, mode: Option<usize>, message: String, advice: &str| {
        reasons.push(Reason { code, mode, message, advice: advice.into() })
    };
    if p < MIN_PERIODS {
        why(
            "too-few-periods",
            None,
            format!("{p} periods averaged: the intervals are trusted from {MIN_PERIODS} periods on"),
            "record longer (the standard or thorough design)",
        );
    }
    if facts.saturated_s > 0.0 {
        why(
            "saturated",
            None,
            format!(
                "the voltage was at the amplifier's limit for {:.3} s: the record is not linear",
                facts.saturated_s
            ),
            "lower the amplitude (the gateway's design keeps it within 40 % of the range)",
        );
    }
    let drift = median(frf.drift.clone());
    if drift > MAX_DRIFT {
        why(
            "not-settled",
            None,
            format!("the first and second halves of the record differ by {drift:.1} standard deviations (median line)"),
            "a longer fade-in (settle_s), or check that nothing changed on the rig during the record",
        );
    }
    if chosen.misfit > MAX_MISFIT {
        why(
            "misfit",
            None,
            format!(
                "the model explains the data only to {:.1} times its noise (normalised misfit; 1 is the noise)",
                chosen.misfit
            ),
            "check the record for saturation or a fault; fit a narrower band",
        );
    }
    for (i, m) in modes.iter().enumerate() {
        let f = m.mode.frequency_hz();
        let k = Some(i + 1);
        if let Some(r) = outside_band(i, f, band_hz) {
            why(r.code, r.mode, r.message, &r.advice);
            continue;
        }
        if m.snr == 0.0 {
            why(
                "low-snr",
                k,
                format!("mode {}: no excited line lies within 12 % of {f:.3} Hz", i + 1),
                "excite lines near it (a longer period, or the gateway's design)",
            );
        } else if m.snr < MIN_SNR {
            why(
                "low-snr",
                k,
                format!(
                    "mode {}: the lines around {f:.3} Hz stand {:.0} dB above the noise (needs 20 dB)",
                    i + 1,
                    10.0 * m.snr.max(1e-300).log10()
                ),
                "more amplitude, or more periods",
            );
        }
        let fh = 0.5 * (m.frequency_ci_hz[1] - m.frequency_ci_hz[0]) / f;
        let zh = 0.5 * (m.damping_ci[1] - m.damping_ci[0]) / m.mode.zeta.abs().max(1e-12);
        if !(fh <= MAX_F_HALF && zh <= MAX_Z_HALF) {
            why(
                "uncertain",
                k,
                format!(
                    "mode {}: frequency +-{:.3} %, damping +-{:.1} % at 95 % (needs at most 1 % and 25 %)",
                    i + 1,
                    100.0 * fh,
                    100.0 * zh
                ),
                "more periods (a longer record: the standard or thorough design); if the gains are far from the \
                 paper's, their loop may hide the mode: identify with the paper's gains",
            );
        }
    }
    let found: Vec<f64> = modes.iter().map(|m| m.mode.frequency_hz()).collect();
    for (j, fp) in missing(predicted_hz, &found, band_hz) {
        why(
            "mode-missing",
            Some(j + 1),
            format!("no mode was found within 15 % of {fp:.3} Hz, where the model predicts its mode {}", j + 1),
            "check the payload the rig carries, or allow more modes",
        );
    }
    let reliable = reasons.is_empty();
    Ok(Identification {
        fit: chosen.fit,
        modes,
        level: 0.95,
        misfit: chosen.misfit,
        misfit_by_order,
        periods: p,
        noise_floor: frf.noise_floor,
        reliable,
        reasons,
    })
}

/// The verdict on a model fitted to a Welch FRF (a noise record: the paper's input), which
/// has no period-to-period spread to give intervals: what the record cannot support. A
/// Hann-windowed segment smears a peak narrower than two bins (fs / nperseg each), so its
/// damping is not measured but the window's; a mode whose band has a mean coherence under
/// 0.9 is not trusted; a misfit over 0.3, a mode outside the band or a predicted mode not
/// found make the model unreliable as well.
pub fn assess_welch(
    fit: &ModalFit,
    frequency_hz: &[f64],
    coherence: &[f64],
    bin_hz: f64,
    band_hz: [f64; 2],
    predicted_hz: &[f64],
) -> Vec<Reason> {
    let mut reasons = Vec::new();
    let mut why = |code: &'static str, mode: Option<usize>, message: String, advice: &str| {
        reasons.push(Reason { code, mode, message, advice: advice.into() })
    };
    if fit.error > 0.3 {
        why(
            "misfit",
            None,
            format!("the model misses the FRF by {:.0} % (relative RMS over the band)", 100.0 * fit.error),
            IDENTIFY_ADVICE,
        );
    }
    for (i, m) in fit.modes.iter().enumerate() {
        let f = m.frequency_hz();
        let k = Some(i + 1);
        if let Some(r) = outside_band(i, f, band_hz) {
            why(r.code, r.mode, r.message, &r.advice);
            continue;
        }
        let near: Vec<f64> =
            frequency_hz.iter().zip(coherence).filter(|(x, _)| (**x - f).abs() <= 0.12 * f).map(|(_, c)| *c).collect();
        let coh = if near.is_empty() { 0.0 } else { near.iter().sum::<f64>() / near.len() as f64 };
        if coh < 0.9 {
            why(
                "low-coherence",
                k,
                format!("mode {}: mean coherence {coh:.2} around {f:.3} Hz (needs 0.9): noise dominates there", i + 1),
                IDENTIFY_ADVICE,
            );
        }
        let width = 2.0 * m.zeta * f;
        if width < 2.0 * bin_hz {
            why(
                "unresolved-damping",
                k,
                format!(
                    "mode {}: its resonance peak ({width:.4} Hz wide) is narrower than two of the record's frequency \
                     steps ({bin_hz:.4} Hz each), so the damping found is that of the analysis window, not the arm's",
                    i + 1
                ),
                IDENTIFY_ADVICE,
            );
        }
    }
    let found: Vec<f64> = fit.modes.iter().map(|m| m.frequency_hz()).collect();
    for (j, fp) in missing(predicted_hz, &found, band_hz) {
        why(
            "mode-missing",
            Some(j + 1),
            format!("the model predicts mode {} near {fp:.3} Hz; no fitted mode is within 15 % of it", j + 1),
            "check the payload the rig carries, or fit more modes",
        );
    }
    reasons
}

/// A fitted mode (index `i`, at `f` Hz) outside the band the record excites.
fn outside_band(i: usize, f: f64, band_hz: [f64; 2]) -> Option<Reason> {
    (f < band_hz[0] || f > band_hz[1]).then(|| Reason {
        code: "outside-band",
        mode: Some(i + 1),
        message: format!(
            "mode {} at {f:.3} Hz lies outside the excited band {:.2}-{:.2} Hz",
            i + 1,
            band_hz[0],
            band_hz[1]
        ),
        advice: "excite a band that covers it, or fit fewer modes".into(),
    })
}

/// The predicted modes (index, Hz) in the band that no `found` frequency is within 15 % of.
fn missing<'a>(
    predicted_hz: &'a [f64],
    found: &'a [f64],
    band_hz: [f64; 2],
) -> impl Iterator<Item = (usize, f64)> + 'a {
    predicted_hz.iter().copied().enumerate().filter(move |&(_, fp)| {
        fp >= band_hz[0] && fp <= band_hz[1] && !found.iter().any(|f| (f - fp).abs() <= 0.15 * fp)
    })
}

/// Where to go from a noise record.
const IDENTIFY_ADVICE: &str = "record the experiment the gateway designs instead (dashboard: Frequency response, \
                               Identify this arm; API: POST /api/v1/analysis/identification-design)";

/// Jackknife half-widths (frequency, damping) at Student's `t`.
fn jackknife_half(s: &[(f64, f64)], p: usize, t: f64) -> (f64, f64) {
    if s.len() < 2 {
        return (f64::INFINITY, f64::INFINITY);
    }
    let n = s.len() as f64;
    let (mf, mz) = (s.iter().map(|x| x.0).sum::<f64>() / n, s.iter().map(|x| x.1).sum::<f64>() / n);
    let k = (p as f64 - 1.0) / p as f64;
    let vf = k * s.iter().map(|x| (x.0 - mf).powi(2)).sum::<f64>();
    let vz = k * s.iter().map(|x| (x.1 - mz).powi(2)).sum::<f64>();
    (t * vf.sqrt(), t * vz.sqrt())
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The 97.5 % quantile of Student's t with `dof` degrees of freedom (a two-sided 95 %
/// interval).
pub fn student_t_975(dof: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
    ];
    if dof == 0 {
        f64::INFINITY
    } else if dof <= 30 {
        T[dof - 1]
    } else {
        1.96 + 2.4 / dof as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn student_t_and_the_amplitude_scale() {
        assert!((student_t_975(5) - 2.571).abs() < 1e-9 && student_t_975(0).is_infinite());
        // Peaks at half the limits: the torque's and velocity's 30 % shares bind (0.6 times).
        let r = scale_amplitude(0.005, [5.0, 2.0, 2.0], [10.0, 4.0, 4.0]);
        assert!((r - 0.005 * 0.6).abs() < 1e-12, "{r}");
        assert_eq!(scale_amplitude(1.0, [1e-6, 1e-6, 1e-6], [10.0, 4.0, 4.0]), MAX_RMS_RAD);
        assert_eq!(Quality::parse("standard"), Some(Quality::Standard));
    }
}
