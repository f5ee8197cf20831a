//! Model frequency responses (Fig. 6): the open loop G_m G2 (theta_m_ref -> Gamma_c with
//! only the inner loop closed) and the closed loop Gamma_c/theta_t_ref, with the
//! attenuation of each resonance in dB.

use super::closed_loop::ClosedLoop;
use crate::controller::{ControllerKind, DesignModel, Gains};
use crate::error::ParamError;
use crate::model::ModalModel;

/// Both responses on one grid, and the attenuation per mode.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFrf {
    pub frequency_hz: Vec<f64>,
    pub open_loop_db: Vec<f64>,
    pub closed_loop_db: Vec<f64>,
    /// Per kept mode: peak of the open loop minus peak of the closed loop near it, dB.
    pub attenuation_db: Vec<f64>,
    /// DC gain of theta_t/theta_t_ref in the closed loop.
    pub tip_dc_gain: f64,
}

fn db(x: num_complex::Complex64) -> f64 {
    20.0 * x.norm().log10()
}

fn log_grid(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f64> {
    let (a, b) = (lo.ln(), hi.ln());
    (0..n).map(move |k| (a + (b - a) * k as f64 / (n - 1) as f64).exp())
}

/// Computes the responses over [f_lo, f_hi] Hz with `points` log-spaced points.
#[allow(clippy::too_many_arguments)]
pub fn model_frf(
    model: &ModalModel,
    kind: ControllerKind,
    gains: &Gains,
    design: &DesignModel,
    nk: f64,
    f_lo: f64,
    f_hi: f64,
    points: usize,
) -> Result<ModelFrf, ParamError> {
    let ol = ClosedLoop::new(model, ControllerKind::Pd, gains, design, nk)?;
    let cl = ClosedLoop::new(model, kind, gains, design, nk)?;
    let tau = std::f64::consts::TAU;
    let frequency_hz: Vec<f64> = log_grid(f_lo, f_hi, points.max(2)).collect();
    let open_loop_db = frequency_hz.iter().map(|f| db(ol.response(&ol.c_gamma, tau * f))).collect();
    let closed_loop_db = frequency_hz.iter().map(|f| db(cl.response(&cl.c_gamma, tau * f))).collect();

    let nyq = 0.45 / crate::params::TS * tau;
    let w: Vec<f64> = model.modes.iter().map(|m| m.omega).collect();
    let mut attenuation_db = Vec::new();
    for i in 0..w.len() {
        let lo = if i == 0 { w[0] / 3.0 } else { (w[i - 1] * w[i]).sqrt() };
        let hi = if i + 1 == w.len() { (w[i] * 1.5).min(nyq) } else { (w[i] * w[i + 1]).sqrt() };
        if lo >= hi {
            break;
        }
        let band = || log_grid(lo, hi, 400).chain(log_grid(w[i] * 0.97, w[i] * 1.03, 301));
        let peak = |l: &ClosedLoop| band().map(|x| db(l.response(&l.c_gamma, x))).fold(f64::NEG_INFINITY, f64::max);
        attenuation_db.push(peak(&ol) - peak(&cl));
    }
    let tip_dc_gain = cl.response(&cl.c_tip, 1e-6).re;
    Ok(ModelFrf { frequency_hz, open_loop_db, closed_loop_db, attenuation_db, tip_dc_gain })
}
