//! The FRF of a periodic record (the multisine the gateway designs): the spectra of every
//! whole period after the fade-in, averaged line by line, with the variance of the mean from
//! the spread between periods. Periodic excitation makes this the right estimator in a
//! closed loop too: the ratio of the averaged output and input spectra at the excited lines
//! is consistent however the noise feeds back, because the noise is not periodic and the
//! excitation is (Pintelon and Schoukens, *System Identification: A Frequency Domain
//! Approach*, ch. 2 and 7). Nothing leaks: a line is exactly a harmonic of the period.
//!
//! What it also measures, for the verdict on the record: the noise floor of the output at
//! the lines not excited, and the drift between the first and second halves of the periods
//! (a transient not yet died out, or a rig that changed during the record).

use num_complex::Complex64;
use rustfft::FftPlanner;

use crate::error::ParamError;

/// A periodic record's FRF at its excited lines.
#[derive(Debug, Clone, PartialEq)]
pub struct PeriodicFrf {
    pub frequency_hz: Vec<f64>,
    /// The averaged output over the averaged input, per line.
    pub h: Vec<Complex64>,
    /// The variance of `h` (of the mean over the periods), per line.
    pub var_h: Vec<f64>,
    /// |h|^2 / var_h: the line's signal-to-noise ratio (power).
    pub snr: Vec<f64>,
    /// Periods averaged.
    pub periods: usize,
    /// Per line, |h of the first half of the periods - h of the second| over its standard
    /// deviation; about 1 for a settled record, far above for a drifting one.
    pub drift: Vec<f64>,
    /// The output's spectrum at the lines not excited, relative to the excited lines' mean
    /// (power): how far the excitation stands above the noise and the non-linearities.
    pub noise_floor: f64,
}

impl PeriodicFrf {
    /// The FRF of `periods` chosen by index (repeats allowed): the bootstrap's resampling.
    pub fn resample(spectra: &Spectra, pick: &[usize]) -> Self {
        average(spectra, pick)
    }
}

/// The per-period spectra of a record at its lines, kept for resampling.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectra {
    pub frequency_hz: Vec<f64>,
    /// u[p][l], y[p][l]: period p, line l.
    pub u: Vec<Vec<Complex64>>,
    pub y: Vec<Vec<Complex64>>,
    pub noise_floor: f64,
}

/// Splits `u` and `y` (sampled at `fs`) into whole periods of `period` samples after the
/// first `skip`, and takes each period's spectrum at harmonics `lines` (k: frequency
/// k fs / period).
pub fn spectra(
    u: &[f64],
    y: &[f64],
    fs: f64,
    period: usize,
    skip: usize,
    lines: &[u32],
) -> Result<Spectra, ParamError> {
    if u.len() != y.len() {
        return Err(ParamError::new("y", format!("must have as many points as u ({}), got {}", u.len(), y.len())));
    }
    if period < 16 {
        return Err(ParamError::new("period", format!("must be at least 16 samples, got {period}")));
    }
    let periods = u.len().saturating_sub(skip) / period;
    if periods < 2 {
        return Err(ParamError::new(
            "duration_s",
            format!(
                "the record holds {periods} whole period(s) after its fade-in: an estimate with an uncertainty needs \
                 at least 2"
            ),
        ));
    }
    if lines.is_empty() || lines.iter().any(|&k| k == 0 || k as usize >= period / 2) {
        return Err(ParamError::new("lines", "must be harmonics between 1 and half the period"));
    }
    if u.iter().chain(y).any(|v| !v.is_finite()) {
        return Err(ParamError::new("u", "records must be finite numbers"));
    }
    let fft = FftPlanner::<f64>::new().plan_fft_forward(period);
    let mut buf = vec![Complex64::default(); period];
    let (mut su, mut sy) = (Vec::with_capacity(periods), Vec::with_capacity(periods));
    let excited: std::collections::BTreeSet<u32> = lines.iter().copied().collect();
    let (k_lo, k_hi) = (lines[0], *lines.last().unwrap_or(&lines[0]));
    let (mut floor, mut floor_n, mut sig, mut sig_n) = (0.0, 0usize, 0.0, 0usize);
    for p in 0..periods {
        let at = skip + p * period;
        let take = |x: &[f64], buf: &mut Vec<Complex64>| {
            for (b, v) in buf.iter_mut().zip(&x[at..at + period]) {
                *b = Complex64::new(*v, 0.0);
            }
        };
        take(u, &mut buf);
        fft.process(&mut buf);
        su.push(lines.iter().map(|&k| buf[k as usize]).collect::<Vec<_>>());
        take(y, &mut buf);
        fft.process(&mut buf);
        sy.push(lines.iter().map(|&k| buf[k as usize]).collect::<Vec<_>>());
        for k in k_lo..=k_hi {
            let pw = buf[k as usize].norm_sqr();
            if excited.contains(&k) {
                sig += pw;
                sig_n += 1;
            } else {
                floor += pw;
                floor_n += 1;
            }
        }
    }
    let noise_floor = if floor_n > 0 && sig > 0.0 { (floor / floor_n as f64) / (sig / sig_n as f64) } else { 0.0 };
    let frequency_hz = lines.iter().map(|&k| k as f64 * fs / period as f64).collect();
    Ok(Spectra { frequency_hz, u: su, y: sy, noise_floor })
}

/// The FRF of all the periods.
pub fn periodic_frf(s: &Spectra) -> PeriodicFrf {
    let all: Vec<usize> = (0..s.u.len()).collect();
    average(s, &all)
}

fn average(s: &Spectra, pick: &[usize]) -> PeriodicFrf {
    let n = s.frequency_hz.len();
    let p = pick.len() as f64;
    let mut h = Vec::with_capacity(n);
    let mut var_h = Vec::with_capacity(n);
    let mut snr = Vec::with_capacity(n);
    let mut drift = Vec::with_capacity(n);
    let half = pick.len() / 2;
    for l in 0..n {
        let mean =
            |idx: &[usize], x: &[Vec<Complex64>]| idx.iter().map(|&i| x[i][l]).sum::<Complex64>() / idx.len() as f64;
        let (mu, my) = (mean(pick, &s.u), mean(pick, &s.y));
        let g = if mu.norm() > 0.0 { my / mu } else { Complex64::new(0.0, 0.0) };
        // The variance of the mean, to first order: var(Y - G U) / (P |U|^2), with the
        // sample variance over the periods (P - 1 degrees of freedom).
        let v = if pick.len() > 1 && mu.norm() > 0.0 {
            let r: f64 = pick.iter().map(|&i| (s.y[i][l] - g * s.u[i][l]).norm_sqr()).sum::<f64>();
            r / (p - 1.0) / (p * mu.norm_sqr())
        } else {
            f64::INFINITY
        };
        let d = if half >= 1 && pick.len() - half >= 1 {
            let (a, b) = pick.split_at(half);
            let ga = mean(a, &s.y) / mean(a, &s.u);
            let gb = mean(b, &s.y) / mean(b, &s.u);
            // Each half's mean has about twice the full mean's variance.
            (ga - gb).norm() / (4.0 * v).sqrt().max(1e-300)
        } else {
            0.0
        };
        snr.push(if v > 0.0 { g.norm_sqr() / v } else { f64::INFINITY });
        h.push(g);
        var_h.push(v);
        drift.push(d);
    }
    PeriodicFrf {
        frequency_hz: s.frequency_hz.clone(),
        h,
        var_h,
        snr,
        periods: pick.len(),
        drift,
        noise_floor: s.noise_floor,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn recovers_a_known_filter_with_an_honest_variance() {
        // y[k] = 0.9 y[k-1] + 0.1 u[k] + noise, u a multisine of period 1000 at lines 5..=200
        // step 5: the estimate at each line is within a few of its standard deviations of the
        // truth, and the variance matches the noise put in.
        let (period, periods) = (1000usize, 16usize);
        let lines: Vec<u32> = (1..=40).map(|i| 5 * i).collect();
        let u: Vec<f64> = (0..period * (periods + 1))
            .map(|t| {
                lines
                    .iter()
                    .enumerate()
                    .map(|(i, &k)| (std::f64::consts::TAU * k as f64 * t as f64 / period as f64 + i as f64).sin())
                    .sum()
            })
            .collect();
        let mut rng = Rng::new(9);
        let mut y = vec![0.0; u.len()];
        for k in 0..u.len() {
            y[k] = 0.1 * u[k] + if k > 0 { 0.9 * y[k - 1] } else { 0.0 };
        }
        for v in &mut y {
            *v += 0.05 * rng.gaussian();
        }
        let s = spectra(&u, &y, 500.0, period, period, &lines).unwrap();
        let f = periodic_frf(&s);
        assert_eq!(f.periods, periods);
        let mut z2 = 0.0;
        for (l, &k) in lines.iter().enumerate() {
            let z = Complex64::from_polar(1.0, std::f64::consts::TAU * k as f64 / period as f64);
            let exact = 0.1 / (1.0 - 0.9 / z);
            z2 += (f.h[l] - exact).norm_sqr() / f.var_h[l];
        }
        // The normalised errors' mean square is about 1 (chi-square with 2 per line / 2).
        let m = z2 / lines.len() as f64;
        assert!((0.5..2.0).contains(&m), "normalised error {m}");
        assert!(f.drift.iter().sum::<f64>() / (lines.len() as f64) < 2.0, "{:?}", f.drift);
        assert!(f.noise_floor > 0.0 && f.noise_floor < 1e-3, "floor {}", f.noise_floor);
        assert!(spectra(&u, &y[..10], 500.0, period, 0, &lines).is_err());
        assert!(spectra(&u[..1500], &y[..1500], 500.0, period, 0, &lines).is_err());
    }
}
