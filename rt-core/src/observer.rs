//! Tip-angle observer (footnote 3 of the paper): a steady-state Kalman filter on the modal
//! model, fed with the encoder angle and the measured coupling torque, never used for
//! control.
//!
//! Model: the plant discretised at Ts (the same [`ModalModel`] as the simulator, Butterworth
//! included) plus an unknown, slowly varying joint torque d (friction), a random walk:
//!   x+ = Phi x + gamma (n K V - d),   d+ = d,   y = [theta_m, Gamma_c].
//! The steady-state gain comes from the filter Riccati equation, solved once at construction
//! by the structured doubling algorithm (quadratic convergence). A step is one gain update
//! and one prediction: ~2 m^2 flops for m = states + 1, no allocation.

use nalgebra::{DMatrix, DVector};

use crate::kernel::{self, Bias};
use crate::model::ModalModel;
use crate::params::{ArmParams, SensorParams, TS};
use crate::signals::Measurement;

/// Random-walk intensity of the disturbance torque per step, N m (lets the estimate follow a
/// friction reversal within a few ticks).
const SIGMA_D: f64 = 0.02;
/// Process noise on the velocities (model error), per step.
const SIGMA_VEL: f64 = 1e-4;

#[derive(Debug, Clone)]
pub struct Observer {
    m: usize,
    /// Column-major Phi (m x m) over one tick.
    phi: Vec<f64>,
    gam: Vec<f64>,
    /// Gain, row-major m x 2.
    k: Vec<f64>,
    c_tip: Vec<f64>,
    filter: usize,
    x: Vec<f64>,
    tmp: Vec<f64>,
    nk: f64,
    started: bool,
}

/// The Kalman design: augmented matrices, covariance and gain.
#[derive(Debug, Clone)]
pub struct KalmanDesign {
    pub phi: DMatrix<f64>,
    pub gam: DVector<f64>,
    pub c: DMatrix<f64>,
    pub q: DMatrix<f64>,
    pub r: DMatrix<f64>,
    /// A-priori steady-state covariance.
    pub p: DMatrix<f64>,
    pub k: DMatrix<f64>,
}

/// Solves P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q by structured doubling.
pub fn filter_riccati(a: &DMatrix<f64>, c: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let m = a.nrows();
    let eye = DMatrix::<f64>::identity(m, m);
    let rinv = r.clone().try_inverse()?;
    let mut ak = a.transpose();
    let mut gk = c.transpose() * rinv * c;
    let mut hk = q.clone();
    for _ in 0..100 {
        let winv = (&eye + &gk * &hk).try_inverse()?;
        let awi = &ak * &winv;
        let a_next = &awi * &ak;
        let g_next = &gk + &awi * &gk * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &winv * &ak;
        let delta = (&h_next - &hk).norm();
        let scale = h_next.norm();
        ak = a_next;
        gk = g_next;
        hk = h_next;
        if delta <= 1e-13 * scale {
            return Some((&hk + hk.transpose()) * 0.5);
        }
    }
    None
}

impl KalmanDesign {
    pub fn new(model: &ModalModel, arm: &ArmParams, sensors: &SensorParams) -> Self {
        let ss = model.state_space();
        let (phi0, gam0) = ss.discretize(TS);
        let n = phi0.nrows();
        let m = n + 1;
        let mut phi = DMatrix::<f64>::zeros(m, m);
        phi.view_mut((0, 0), (n, n)).copy_from(&phi0);
        for i in 0..n {
            phi[(i, n)] = -gam0[i];
        }
        phi[(n, n)] = 1.0;
        let mut gam = DVector::<f64>::zeros(m);
        gam.rows_mut(0, n).copy_from(&gam0);
        let mut c = DMatrix::<f64>::zeros(2, m);
        c[(0, 0)] = 1.0;
        c[(1, ss.filter)] = 1.0;
        let mut q = DMatrix::<f64>::zeros(m, m);
        for i in (1..n).step_by(2) {
            q[(i, i)] = SIGMA_VEL * SIGMA_VEL;
        }
        q[(n, n)] = SIGMA_D * SIGMA_D;
        let enc = std::f64::consts::TAU / (sensors.encoder_cpr as f64 * arm.gear);
        let adc = 2.0 * sensors.adc_range_v / (1u64 << sensors.adc_bits) as f64 / sensors.gauge_v_per_nm;
        let noise = sensors.gauge_noise_v / sensors.gauge_v_per_nm;
        let r =
            DMatrix::<f64>::from_diagonal(&DVector::from_vec(vec![enc * enc / 12.0, noise * noise + adc * adc / 12.0]));
        let p = filter_riccati(&phi, &c, &q, &r).unwrap_or_else(|| DMatrix::<f64>::identity(m, m) * 1e-6);
        let s = &c * &p * c.transpose() + &r;
        let k = &p * c.transpose() * s.try_inverse().unwrap_or_else(|| DMatrix::<f64>::identity(2, 2));
        Self { phi, gam, c, q, r, p, k }
    }
}

impl Observer {
    pub fn new(model: &ModalModel, arm: &ArmParams, sensors: &SensorParams) -> Self {
        kernel::prepare();
        let d = KalmanDesign::new(model, arm, sensors);
        let m = d.phi.nrows();
        let ss = model.state_space();
        let mut c_tip = vec![0.0; m];
        c_tip[..m - 1].copy_from_slice(ss.c_tip.as_slice());
        Self {
            m,
            // Column-major, as nalgebra keeps it.
            phi: d.phi.iter().copied().collect(),
            gam: d.gam.iter().copied().collect(),
            k: (0..m).flat_map(|i| [d.k[(i, 0)], d.k[(i, 1)]]).collect(),
            c_tip,
            filter: ss.filter,
            x: vec![0.0; m],
            tmp: vec![0.0; m],
            nk: arm.nk(),
            started: false,
        }
    }

    /// Corrects with this tick's measurement, returns the tip estimate, and predicts the
    /// next tick for the voltage applied now.
    #[inline]
    pub fn step(&mut self, meas: &Measurement, applied_v: f64) -> f64 {
        if !self.started {
            self.x.iter_mut().for_each(|v| *v = 0.0);
            self.x[0] = meas.theta_m;
            self.started = true;
        }
        let e0 = meas.theta_m - self.x[0];
        let e1 = meas.gamma_c - self.x[self.filter];
        for i in 0..self.m {
            self.x[i] += self.k[2 * i] * e0 + self.k[2 * i + 1] * e1;
        }
        let est = self.c_tip.iter().zip(&self.x).map(|(c, x)| c * x).sum();
        let u = self.nk * applied_v;
        // x' = (Phi x) + gam u, each row's sum from its first term in the row's order (what
        // `Iterator::sum`, a fold from -0.0, gives: -0.0 + a is a, bit for bit), then gam u.
        kernel::affine(&mut self.tmp, &self.phi, &self.x, &self.gam, u, Bias::Last);
        std::mem::swap(&mut self.x, &mut self.tmp);
        est
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Payload, PlantPreset};

    #[test]
    fn riccati_solution_satisfies_the_equation() {
        for m in [0.0, 0.3] {
            let model =
                ModalModel::new(PlantPreset::Table1, &ArmParams::default(), &SensorParams::default(), &Payload::new(m));
            let d = KalmanDesign::new(&model, &ArmParams::default(), &SensorParams::default());
            let (a, c, p) = (&d.phi, &d.c, &d.p);
            let s = c * p * c.transpose() + &d.r;
            let rhs =
                a * p * a.transpose() - a * p * c.transpose() * s.try_inverse().unwrap() * c * p * a.transpose() + &d.q;
            let rel = (&rhs - p).norm() / p.norm();
            assert!(rel < 1e-8, "Riccati residual {rel}");
            // The estimation error dynamics (I - K C) Phi are stable.
            let m_ = d.phi.nrows();
            let e = (DMatrix::<f64>::identity(m_, m_) - &d.k * c) * a;
            let rho = e.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max);
            assert!(rho < 1.0, "observer spectral radius {rho}");
        }
    }
}
