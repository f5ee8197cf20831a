//! Identification: a modal model of the arm fitted to a measured FRF of G2 = Gamma_c/theta_m
//! (Fig. 5 -> Eq. 24), by vector fitting.
//!
//! The model is the one the simulator and the analysis use (see [`crate::model`]):
//!
//!   G2(s) = s^2 [J_res + sum_i (b1_i s + b0_i) / (s^2 + 2 zeta_i omega_i s + omega_i^2)]
//!
//! with b0_i = r_i (Eq. 24's numerators: gamma_i^2 omega_i^2) and J_res the inertia of the
//! modes left out (the feed-through). The measured FRF also holds the strain bridge: its gain
//! and its 300 Hz Butterworth are known from the sensor model and divided out first, so the
//! fit describes the arm, not the sensor.
//!
//! Vector fitting (Gustavsen and Semlyen, 1999) suits lightly damped structures: it fits
//! poles and residues of a rational function by iterated *linear* least squares, relocating
//! the poles each pass (the zeros of a weighting function sigma), so it needs no initial
//! guess beyond poles spread over the band. Here every pole comes in a complex-conjugate
//! pair (a mode) and the fit is real (conjugate-symmetric); unstable poles are flipped into
//! the left half-plane; weights are coherence / |f| (a relative fit, so the higher modes'
//! small residues count as much as the first's).

use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;

use crate::error::ParamError;

/// Largest number of modes a fit may ask for.
pub const MAX_FIT_MODES: usize = 8;
/// Pole relocation passes.
const PASSES: usize = 20;

/// One identified mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FittedMode {
    /// rad/s
    pub omega: f64,
    pub zeta: f64,
    /// b0 = r_i, N m/rad (Eq. 24's numerator).
    pub residue: f64,
    /// b1, the numerator's s term (2 zeta omega gamma^2 in the model's form).
    pub b1: f64,
    /// Relative RMS misfit over the band around the mode ([0.8, 1.25] omega).
    pub local_error: f64,
    /// Mean coherence over that band.
    pub coherence: f64,
}

impl FittedMode {
    pub fn frequency_hz(&self) -> f64 {
        self.omega / std::f64::consts::TAU
    }
    /// A number in [0, 1] saying how far to trust the mode: the coherence around it, less
    /// the misfit there.
    pub fn confidence(&self) -> f64 {
        (self.coherence * (1.0 - self.local_error.min(1.0))).clamp(0.0, 1.0)
    }
}

/// A fitted model of G2.
#[derive(Debug, Clone, PartialEq)]
pub struct ModalFit {
    /// By frequency.
    pub modes: Vec<FittedMode>,
    /// J_res, kg m^2.
    pub feedthrough: f64,
    /// The s^2 term of G2/s^2 (kg m^2 s^2) that stands, with the feed-through, for the modes
    /// above the band (their static part and its first correction); 0 where not fitted.
    pub curvature: f64,
    /// Relative RMS misfit over the fitted band, weighted like the fit.
    pub error: f64,
    /// The band fitted, Hz, and how many FRF points it had.
    pub band_hz: [f64; 2],
    pub points: usize,
}

impl ModalFit {
    /// G2 of the fitted arm at `omega` (rad/s), before the sensor.
    pub fn g2(&self, omega: f64) -> Complex64 {
        let s = Complex64::new(0.0, omega);
        let mut f = Complex64::new(self.feedthrough, 0.0) + self.curvature * s * s;
        for m in &self.modes {
            f += (m.b1 * s + m.residue) / (s * s + 2.0 * m.zeta * m.omega * s + m.omega * m.omega);
        }
        s * s * f
    }
}

/// The known sensor between the true coupling torque and the measured one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    /// Measured per true.
    pub gauge_gain: f64,
    /// Butterworth (2nd order) cut-off, rad/s.
    pub filter_wc: f64,
}

impl Sensor {
    pub fn response(&self, omega: f64) -> Complex64 {
        let s = Complex64::new(0.0, omega);
        let wc = self.filter_wc;
        self.gauge_gain * wc * wc / (s * s + std::f64::consts::SQRT_2 * wc * s + wc * wc)
    }
}

/// Fits `modes` modes to the measured G2 (`h` at `frequency_hz`, with its `coherence`),
/// over `band_hz`, after dividing out `sensor`.
pub fn fit_g2(
    frequency_hz: &[f64],
    h: &[Complex64],
    coherence: &[f64],
    band_hz: [f64; 2],
    modes: usize,
    sensor: &Sensor,
) -> Result<ModalFit, ParamError> {
    if !(1..=MAX_FIT_MODES).contains(&modes) {
        return Err(ParamError::new("modes", format!("must be an integer in [1, {MAX_FIT_MODES}], got {modes}")));
    }
    let mut pts = Vec::new();
    for ((&f, &hk), &c) in frequency_hz.iter().zip(h).zip(coherence) {
        if f < band_hz[0] || f > band_hz[1] || f <= 0.0 || !hk.re.is_finite() || !hk.im.is_finite() || hk.norm() == 0.0
        {
            continue;
        }
        let w = std::f64::consts::TAU * f;
        let s = Complex64::new(0.0, w);
        let fk = hk / (s * s * sensor.response(w));
        pts.push((w, fk, c.clamp(0.0, 1.0)));
    }
    if pts.len() < 4 * modes + 2 {
        return Err(ParamError::new(
            "modes",
            format!(
                "{} FRF points in the band {:.2}-{:.2} Hz are too few for {modes} modes (need {})",
                pts.len(),
                band_hz[0],
                band_hz[1],
                4 * modes + 2
            ),
        ));
    }
    let weight: Vec<f64> = pts.iter().map(|(_, f, c)| c.sqrt() / f.norm().max(1e-300)).collect();
    let (w_lo, w_hi) = (pts[0].0, pts[pts.len() - 1].0);
    // Starting poles: pairs spread logarithmically over the band, lightly damped.
    let mut poles: Vec<Complex64> = (0..modes)
        .map(|i| {
            let x = (i as f64 + 0.5) / modes as f64;
            let b = w_lo * (w_hi / w_lo).powf(x);
            Complex64::new(-b / 100.0, b)
        })
        .collect();
    for _ in 0..PASSES {
        poles = relocate(&pts, &weight, &poles, false);
    }
    let (residues, d, _) = residues(&pts, &weight, &poles, false);
    let mut fitted: Vec<FittedMode> = poles.iter().zip(&residues).map(|(a, c)| mode_of(*a, *c, 0.0)).collect();
    fitted.sort_by(|a, b| a.omega.total_cmp(&b.omega));
    let model = |w: f64| {
        let s = Complex64::new(0.0, w);
        let mut f = Complex64::new(d, 0.0);
        for m in &fitted {
            f += (m.b1 * s + m.residue) / (s * s + 2.0 * m.zeta * m.omega * s + m.omega * m.omega);
        }
        f
    };
    let misfit = |sel: &dyn Fn(f64) -> bool| {
        let (mut num, mut den, mut coh, mut n) = (0.0, 0.0, 0.0, 0usize);
        for (k, (w, f, c)) in pts.iter().enumerate() {
            if sel(*w) {
                num += (weight[k] * (model(*w) - f).norm()).powi(2);
                den += (weight[k] * f.norm()).powi(2);
                coh += c;
                n += 1;
            }
        }
        let err = if den > 0.0 { (num / den).sqrt() } else { 1.0 };
        (err, if n > 0 { coh / n as f64 } else { 0.0 })
    };
    let error = misfit(&|_| true).0;
    let local: Vec<(f64, f64)> = fitted
        .iter()
        .map(|m| {
            let om = m.omega;
            misfit(&|w| w >= 0.8 * om && w <= 1.25 * om)
        })
        .collect();
    for (m, (e, c)) in fitted.iter_mut().zip(local) {
        m.local_error = e;
        m.coherence = c;
    }
    Ok(ModalFit { modes: fitted, feedthrough: d, curvature: 0.0, error, band_hz, points: pts.len() })
}

/// A fit with known uncertainty: `h` at `frequency_hz` with the standard deviation `std_h`
/// of each point (from the spread between periods), weighted by 1 / std (the maximum
/// likelihood weighting for Gaussian errors), the sensor divided out, the modes above the
/// band standing in the feed-through and an s^2 term. `start` gives the starting poles
/// (rad/s, upper half-plane; a bootstrap refit starts from the first fit's), else they are
/// spread over the band. The misfit reported is the weighted cost over its degrees of
/// freedom: about 1 when the model explains the data to its noise.
pub fn fit_weighted(
    frequency_hz: &[f64],
    h: &[Complex64],
    std_h: &[f64],
    band_hz: [f64; 2],
    modes: usize,
    sensor: &Sensor,
    start: Option<&[Complex64]>,
) -> Result<WeightedFit, ParamError> {
    if !(1..=MAX_FIT_MODES).contains(&modes) {
        return Err(ParamError::new("modes", format!("must be an integer in [1, {MAX_FIT_MODES}], got {modes}")));
    }
    let mut pts = Vec::new();
    let mut weight = Vec::new();
    for ((&f, &hk), &sd) in frequency_hz.iter().zip(h).zip(std_h) {
        if f < band_hz[0]
            || f > band_hz[1]
            || f <= 0.0
            || !(hk.re.is_finite() && hk.im.is_finite())
            || sd.is_nan()
            || sd <= 0.0
        {
            continue;
        }
        let w = std::f64::consts::TAU * f;
        let s = Complex64::new(0.0, w);
        let scale = s * s * sensor.response(w);
        pts.push((w, hk / scale, 1.0));
        weight.push(scale.norm() / sd);
    }
    let params = 4 * modes + 2;
    if pts.len() * 2 <= params + 2 {
        return Err(ParamError::new(
            "modes",
            format!("{} lines in the band are too few for {modes} modes (need {})", pts.len(), params / 2 + 2),
        ));
    }
    let (w_lo, w_hi) = (pts[0].0, pts[pts.len() - 1].0);
    let mut poles: Vec<Complex64> = match start {
        Some(p) if p.len() == modes => p.to_vec(),
        _ => (0..modes)
            .map(|i| {
                let x = (i as f64 + 0.5) / modes as f64;
                let b = w_lo * (w_hi / w_lo).powf(x);
                Complex64::new(-b / 100.0, b)
            })
            .collect(),
    };
    let passes = if start.is_some() { 6 } else { PASSES };
    for _ in 0..passes {
        poles = relocate(&pts, &weight, &poles, true);
    }
    let (res, d, e) = residues(&pts, &weight, &poles, true);
    let mut order: Vec<usize> = (0..modes).collect();
    order.sort_by(|&a, &b| poles[a].norm().total_cmp(&poles[b].norm()));
    let poles: Vec<Complex64> = order.iter().map(|&i| poles[i]).collect();
    let res: Vec<Complex64> = order.iter().map(|&i| res[i]).collect();
    let fitted: Vec<FittedMode> = poles.iter().zip(&res).map(|(a, c)| mode_of(*a, *c, 1.0)).collect();
    let fit = ModalFit { modes: fitted, feedthrough: d, curvature: e, error: 0.0, band_hz, points: pts.len() };
    let model = |w: f64| fit.g2(w) / (Complex64::new(0.0, w) * Complex64::new(0.0, w));
    let mut cost = 0.0;
    let (mut num, mut den) = (0.0, 0.0);
    let mut local = vec![(0.0, 0.0); modes];
    for (k, (w, f, _)) in pts.iter().enumerate() {
        let r = (model(*w) - f).norm_sqr();
        cost += weight[k] * weight[k] * r;
        num += r / f.norm_sqr().max(1e-300);
        den += 1.0;
        for (i, m) in fit.modes.iter().enumerate() {
            if *w >= 0.8 * m.omega && *w <= 1.25 * m.omega {
                local[i].0 += r;
                local[i].1 += f.norm_sqr();
            }
        }
    }
    let mut fit = fit;
    fit.error = (num / den).sqrt();
    for (m, (a, b)) in fit.modes.iter_mut().zip(local) {
        m.local_error = if b > 0.0 { (a / b).sqrt() } else { 1.0 };
    }
    let dof = (2 * pts.len() - params) as f64;
    Ok(WeightedFit { fit, poles, misfit: cost / dof, dof })
}

/// A weighted fit, its poles (to start a refit from) and its normalised misfit.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedFit {
    pub fit: ModalFit,
    pub poles: Vec<Complex64>,
    /// Weighted cost over the degrees of freedom (about 1: explained to the noise).
    pub misfit: f64,
    pub dof: f64,
}

/// The mode of pole `a` (upper half-plane) with residue `c` at it, in the model's form.
fn mode_of(a: Complex64, c: Complex64, coherence: f64) -> FittedMode {
    let omega = a.norm();
    FittedMode {
        omega,
        zeta: -a.re / omega,
        residue: -2.0 * (c * a.conj()).re,
        b1: 2.0 * c.re,
        local_error: 0.0,
        coherence,
    }
}

/// The two real basis functions of a pole pair `a`, `conj(a)` at `s`.
fn basis(s: Complex64, a: Complex64) -> (Complex64, Complex64) {
    let (p, q) = (1.0 / (s - a), 1.0 / (s - a.conj()));
    let j = Complex64::new(0.0, 1.0);
    (p + q, j * p - j * q)
}

/// Weighted real least squares: rows are (Re, Im) of each complex equation.
fn solve(rows: &[(Vec<Complex64>, Complex64)], weight: &[f64]) -> DVector<f64> {
    let n = rows[0].0.len();
    let mut a = DMatrix::<f64>::zeros(2 * rows.len(), n);
    let mut b = DVector::<f64>::zeros(2 * rows.len());
    for (k, (coef, rhs)) in rows.iter().enumerate() {
        for (j, c) in coef.iter().enumerate() {
            a[(2 * k, j)] = weight[k] * c.re;
            a[(2 * k + 1, j)] = weight[k] * c.im;
        }
        b[2 * k] = weight[k] * rhs.re;
        b[2 * k + 1] = weight[k] * rhs.im;
    }
    // Column scaling keeps the system well conditioned across decades of frequency.
    let scale: Vec<f64> = (0..n).map(|j| a.column(j).norm().max(1e-300)).collect();
    for (j, s) in scale.iter().enumerate() {
        a.column_mut(j).scale_mut(1.0 / s);
    }
    let x = a.svd(true, true).solve(&b, 1e-13).unwrap_or_else(|_| DVector::zeros(n));
    DVector::from_iterator(n, x.iter().zip(&scale).map(|(v, s)| v / s))
}

/// One pass of vector fitting: the zeros of sigma become the new poles.
fn relocate(pts: &[(f64, Complex64, f64)], weight: &[f64], poles: &[Complex64], quad: bool) -> Vec<Complex64> {
    let n = poles.len();
    let q = usize::from(quad);
    let rows: Vec<(Vec<Complex64>, Complex64)> = pts
        .iter()
        .map(|(w, f, _)| {
            let s = Complex64::new(0.0, *w);
            let mut coef = Vec::with_capacity(4 * n + 1);
            for a in poles {
                let (p1, p2) = basis(s, *a);
                coef.push(p1);
                coef.push(p2);
            }
            coef.push(Complex64::new(1.0, 0.0));
            if quad {
                coef.push(s * s);
            }
            for a in poles {
                let (p1, p2) = basis(s, *a);
                coef.push(-f * p1);
                coef.push(-f * p2);
            }
            (coef, *f)
        })
        .collect();
    let x = solve(&rows, weight);
    let ct = &x.as_slice()[2 * n + 1 + q..];
    // Zeros of sigma = eigenvalues of A - b c~^T in the real block form.
    let mut m = DMatrix::<f64>::zeros(2 * n, 2 * n);
    for (i, a) in poles.iter().enumerate() {
        let k = 2 * i;
        m[(k, k)] = a.re;
        m[(k, k + 1)] = a.im;
        m[(k + 1, k)] = -a.im;
        m[(k + 1, k + 1)] = a.re;
    }
    for i in 0..n {
        for j in 0..2 * n {
            m[(2 * i, j)] -= 2.0 * ct[j];
        }
    }
    let mut eig: Vec<Complex64> = m.complex_eigenvalues().iter().map(|z| Complex64::new(z.re, z.im)).collect();
    // Stable, upper half-plane; real ones are paired up again.
    for z in &mut eig {
        if z.re > 0.0 {
            z.re = -z.re;
        }
    }
    let mut out: Vec<Complex64> = eig.iter().filter(|z| z.im > 1e-9 * z.norm()).copied().collect();
    let mut real: Vec<f64> = eig.iter().filter(|z| z.im.abs() <= 1e-9 * z.norm()).map(|z| z.re).collect();
    real.sort_by(|a, b| a.total_cmp(b));
    for pair in real.chunks(2) {
        let w = pair.iter().map(|r| r.abs()).product::<f64>().sqrt().max(pair[0].abs());
        out.push(Complex64::new(-w / 100.0, w));
    }
    out.truncate(n);
    while out.len() < n {
        out.push(poles[out.len()]);
    }
    out
}

/// Residues (one per pair, at the upper pole) and the feed-through for fixed poles.
fn residues(
    pts: &[(f64, Complex64, f64)],
    weight: &[f64],
    poles: &[Complex64],
    quad: bool,
) -> (Vec<Complex64>, f64, f64) {
    let rows: Vec<(Vec<Complex64>, Complex64)> = pts
        .iter()
        .map(|(w, f, _)| {
            let s = Complex64::new(0.0, *w);
            let mut coef = Vec::with_capacity(2 * poles.len() + 1);
            for a in poles {
                let (p1, p2) = basis(s, *a);
                coef.push(p1);
                coef.push(p2);
            }
            coef.push(Complex64::new(1.0, 0.0));
            if quad {
                coef.push(s * s);
            }
            (coef, *f)
        })
        .collect();
    let x = solve(&rows, weight);
    let c = (0..poles.len()).map(|i| Complex64::new(x[2 * i], x[2 * i + 1])).collect();
    let e = if quad { x[2 * poles.len() + 1] } else { 0.0 };
    (c, x[2 * poles.len()], e)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor() -> Sensor {
        Sensor { gauge_gain: 1.0, filter_wc: std::f64::consts::TAU * 300.0 }
    }

    #[test]
    fn recovers_an_exact_three_mode_g2() {
        let truth = ModalFit {
            modes: [(6.6, 0.005, 3.95), (40.8, 0.003, 3.69), (114.9, 0.0018, 2.68)]
                .iter()
                .map(|&(omega, zeta, residue)| FittedMode {
                    omega,
                    zeta,
                    residue,
                    b1: 2.0 * zeta * residue / omega,
                    local_error: 0.0,
                    coherence: 1.0,
                })
                .collect(),
            feedthrough: 0.01,
            curvature: 0.0,
            error: 0.0,
            band_hz: [0.2, 40.0],
            points: 0,
        };
        let f: Vec<f64> = (1..2000).map(|k| k as f64 * 0.02).collect();
        let h: Vec<Complex64> = f
            .iter()
            .map(|f| truth.g2(std::f64::consts::TAU * f) * sensor().response(std::f64::consts::TAU * f))
            .collect();
        let coh = vec![1.0; f.len()];
        let fit = fit_g2(&f, &h, &coh, [0.2, 39.0], 3, &sensor()).unwrap();
        for (a, b) in fit.modes.iter().zip(&truth.modes) {
            assert!((a.omega - b.omega).abs() < 1e-6 * b.omega, "{a:?} vs {b:?}");
            assert!((a.residue - b.residue).abs() < 1e-5 * b.residue, "{a:?} vs {b:?}");
            assert!((a.zeta - b.zeta).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        assert!((fit.feedthrough - 0.01).abs() < 1e-8 && fit.error < 1e-6, "{fit:?}");
        assert!(fit_g2(&f, &h, &coh, [0.2, 39.0], 0, &sensor()).is_err());
        assert!(fit_g2(&f[..5], &h[..5], &coh[..5], [0.0, 100.0], 3, &sensor()).is_err());
    }
}
