//! FRF estimation from records: Welch averaging with the H1 estimator.
//!
//! H1(f) = S_uy(f) / S_uu(f) over Hann-windowed segments with 50 % overlap; the coherence
//! says where the estimate can be trusted. This is what turns an identification experiment
//! (band-limited noise on theta_m_ref, Sec. V) into Fig. 5.

use num_complex::Complex64;
use rustfft::FftPlanner;

use crate::error::ParamError;

#[derive(Debug, Clone, PartialEq)]
pub struct EstimatedFrf {
    pub frequency_hz: Vec<f64>,
    pub h: Vec<Complex64>,
    pub coherence: Vec<f64>,
    pub segments: usize,
}

impl EstimatedFrf {
    pub fn magnitude_db(&self) -> Vec<f64> {
        self.h.iter().map(|h| 20.0 * h.norm().log10()).collect()
    }
}

/// Estimates y/u from equally sampled records at `fs` Hz with segments of `nperseg` points
/// (a power of two is fastest; any length >= 16 works).
pub fn h1(u: &[f64], y: &[f64], fs: f64, nperseg: usize) -> Result<EstimatedFrf, ParamError> {
    if u.len() != y.len() {
        return Err(ParamError::new("y", format!("must have as many points as u ({}), got {}", u.len(), y.len())));
    }
    if nperseg < 16 || nperseg > u.len() {
        return Err(ParamError::new("nperseg", format!("must be in [16, {}], got {nperseg}", u.len())));
    }
    if !(fs.is_finite() && fs > 0.0) {
        return Err(ParamError::new("fs", format!("must be a positive number, got {fs}")));
    }
    if u.iter().chain(y).any(|v| !v.is_finite()) {
        return Err(ParamError::new("u", "records must be finite numbers"));
    }
    let fft = FftPlanner::<f64>::new().plan_fft_forward(nperseg);
    let window: Vec<f64> =
        (0..nperseg).map(|k| 0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / nperseg as f64).cos()).collect();
    let nf = nperseg / 2 + 1;
    let (mut suu, mut syy) = (vec![0.0; nf], vec![0.0; nf]);
    let mut suy = vec![Complex64::new(0.0, 0.0); nf];
    let step = nperseg / 2;
    let mut segments = 0;
    let (mut bu, mut by) = (vec![Complex64::default(); nperseg], vec![Complex64::default(); nperseg]);
    let mut start = 0;
    while start + nperseg <= u.len() {
        let mu = u[start..start + nperseg].iter().sum::<f64>() / nperseg as f64;
        let my = y[start..start + nperseg].iter().sum::<f64>() / nperseg as f64;
        for k in 0..nperseg {
            bu[k] = Complex64::new((u[start + k] - mu) * window[k], 0.0);
            by[k] = Complex64::new((y[start + k] - my) * window[k], 0.0);
        }
        fft.process(&mut bu);
        fft.process(&mut by);
        for k in 0..nf {
            suu[k] += bu[k].norm_sqr();
            syy[k] += by[k].norm_sqr();
            suy[k] += bu[k].conj() * by[k];
        }
        segments += 1;
        start += step;
    }
    let frequency_hz = (0..nf).map(|k| k as f64 * fs / nperseg as f64).collect();
    let h = (0..nf).map(|k| if suu[k] > 0.0 { suy[k] / suu[k] } else { Complex64::new(0.0, 0.0) }).collect();
    let coherence = (0..nf)
        .map(|k| if suu[k] > 0.0 && syy[k] > 0.0 { suy[k].norm_sqr() / (suu[k] * syy[k]) } else { 0.0 })
        .collect();
    Ok(EstimatedFrf { frequency_hz, h, coherence, segments })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn recovers_a_known_first_order_filter() {
        // y[k] = 0.9 y[k-1] + 0.1 u[k]: H(z) = 0.1 / (1 - 0.9 z^-1).
        let mut rng = Rng::new(4);
        let u: Vec<f64> = (0..65_536).map(|_| rng.gaussian()).collect();
        let mut y = vec![0.0; u.len()];
        for k in 0..u.len() {
            y[k] = 0.1 * u[k] + if k > 0 { 0.9 * y[k - 1] } else { 0.0 };
        }
        let est = h1(&u, &y, 500.0, 1024).unwrap();
        for (i, f) in est.frequency_hz.iter().enumerate().skip(1).step_by(37) {
            let z = Complex64::from_polar(1.0, std::f64::consts::TAU * f / 500.0);
            let exact = 0.1 / (1.0 - 0.9 / z);
            assert!((est.h[i] - exact).norm() < 0.05 * exact.norm() + 1e-3, "f={f}: {} vs {exact}", est.h[i]);
            assert!(est.coherence[i] > 0.98);
        }
        assert!(h1(&u, &y[..10], 500.0, 1024).is_err());
    }
}
