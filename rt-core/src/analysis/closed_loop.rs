//! The loop linearised about rest, as one discrete-time state space at Ts.
//!
//! State: plant (ZOH at Ts) | previous encoder angle | reference prefilter | Gamma_c filter.
//! Its eigenvalues are the closed-loop poles; evaluated on the unit circle it gives the
//! frequency responses.

use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;

use crate::controller::{Controller, ControllerKind, DesignModel, Gains};
use crate::error::ParamError;
use crate::filter::Biquad;
use crate::model::ModalModel;
use crate::params::TS;

/// Discrete closed loop: z+ = A z + b u_ref, with u_ref = r + c1 r' + c2 r''.
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    /// Rows giving the measured coupling torque, the true tip angle and the joint angle.
    pub c_gamma: DVector<f64>,
    pub c_tip: DVector<f64>,
    pub c_theta: DVector<f64>,
    pub c1: f64,
    pub c2: f64,
}

/// A model's continuous state space and its ZOH discretisation at Ts.
#[derive(Debug, Clone)]
pub struct Plant {
    pub ss: crate::model::StateSpace,
    pub phi: DMatrix<f64>,
    pub gam: DVector<f64>,
}

impl Plant {
    pub fn new(model: &ModalModel) -> Self {
        let ss = model.state_space();
        let (phi, gam) = ss.discretize(TS);
        Self { ss, phi, gam }
    }
}

/// Adds a filter's `order` states at `at`; returns (A, B, C, D) rows to place.
fn filter_blocks(f: &Biquad) -> (usize, [[f64; 2]; 2], [f64; 2], f64) {
    let (a, b, d) = f.state_space();
    (f.order, a, b, d)
}

impl ClosedLoop {
    pub fn new(
        model: &ModalModel,
        kind: ControllerKind,
        gains: &Gains,
        design: &DesignModel,
        nk: f64,
    ) -> Result<Self, ParamError> {
        Self::with_plant(&Plant::new(model), kind, gains, design, nk)
    }

    /// [`ClosedLoop::new`] on a plant discretised once (a gain search builds many loops
    /// around the same plant).
    pub fn with_plant(
        plant: &Plant,
        kind: ControllerKind,
        gains: &Gains,
        design: &DesignModel,
        nk: f64,
    ) -> Result<Self, ParamError> {
        let ctl = Controller::new(kind, gains, design)?;
        let p = ctl.parts();
        let (ss, phi, gam) = (&plant.ss, &plant.phi, &plant.gam);
        let n = phi.nrows();
        let (np, pa, pb, pd) = filter_blocks(&p.pre);
        let (nf, fa, fb, fd) = filter_blocks(&p.fb);
        let i_prev = n;
        let i_pre = n + 1;
        let i_fb = i_pre + np;
        let dim = i_fb + nf;
        let f = ss.filter;

        // Signals as rows over z (and the coefficient on u_ref).
        let mut theta = DVector::<f64>::zeros(dim);
        theta[0] = 1.0;
        let mut gamma_c = DVector::<f64>::zeros(dim);
        gamma_c[f] = 1.0;
        // y_pre = s_pre[0] + pd u ; y_fb = s_fb[0] + fd Gamma
        let mut theta_ref = DVector::<f64>::zeros(dim);
        if np > 0 {
            theta_ref[i_pre] = 1.0;
        }
        if nf > 0 {
            theta_ref[i_fb] -= 1.0;
        }
        theta_ref -= &gamma_c * fd;
        let theta_ref_u = pd;
        let mut dtheta = &theta * (1.0 / TS);
        dtheta[i_prev] -= 1.0 / TS;
        let v = &gamma_c * p.inv_nk + (&theta_ref - &theta) * p.kp - &dtheta * p.kv;
        let v_u = p.kp * theta_ref_u;

        let mut a = DMatrix::<f64>::zeros(dim, dim);
        let mut b = DVector::<f64>::zeros(dim);
        // plant
        a.view_mut((0, 0), (n, n)).copy_from(phi);
        for i in 0..n {
            for j in 0..dim {
                a[(i, j)] += gam[i] * nk * v[j];
            }
            b[i] = gam[i] * nk * v_u;
        }
        // previous angle
        a[(i_prev, 0)] = 1.0;
        // prefilter driven by u_ref, Gamma filter driven by Gamma_c
        for r in 0..np {
            for c in 0..np {
                a[(i_pre + r, i_pre + c)] = pa[r][c];
            }
            b[i_pre + r] = pb[r];
        }
        for r in 0..nf {
            for c in 0..nf {
                a[(i_fb + r, i_fb + c)] = fa[r][c];
            }
            a[(i_fb + r, f)] += fb[r];
        }
        let mut c_tip = DVector::<f64>::zeros(dim);
        c_tip.rows_mut(0, n).copy_from(&ss.c_tip);
        Ok(Self { a, b, c_gamma: gamma_c, c_tip, c_theta: theta, c1: p.c1, c2: p.c2 })
    }

    /// Closed-loop poles in the z-plane. A matrix the eigen solver cannot take (non-finite
    /// or astronomically large entries from degenerate gains, on which its unbounded QR
    /// iteration would never converge) gives one pole at infinity, i.e. "unstable", instead
    /// of hanging the request.
    pub fn poles_z(&self) -> Vec<Complex64> {
        if !self.a.iter().all(|v| v.is_finite() && v.abs() < 1e100) {
            return vec![Complex64::new(f64::INFINITY, 0.0)];
        }
        self.a.complex_eigenvalues().iter().copied().collect()
    }

    /// Response of `row . z` to a sinusoidal reference at `omega` rad/s.
    pub fn response(&self, row: &DVector<f64>, omega: f64) -> Complex64 {
        let dim = self.a.nrows();
        let z = Complex64::from_polar(1.0, omega * TS);
        let jw = Complex64::new(0.0, omega);
        let u = Complex64::new(1.0, 0.0) + jw * self.c1 + jw * jw * self.c2;
        let m = DMatrix::<Complex64>::from_fn(dim, dim, |i, j| {
            let d = if i == j { z } else { Complex64::new(0.0, 0.0) };
            d - Complex64::new(self.a[(i, j)], 0.0)
        });
        let rhs = DVector::<Complex64>::from_fn(dim, |i, _| Complex64::new(self.b[i], 0.0) * u);
        match m.lu().solve(&rhs) {
            Some(x) => x.iter().zip(row.iter()).map(|(xi, ri)| xi * ri).sum(),
            None => Complex64::new(f64::INFINITY, 0.0),
        }
    }
}

/// A pole as the API reports it: its s-plane equivalent s = ln(z)/Ts, rad/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pole {
    pub re: f64,
    pub im: f64,
    /// |z|: stable when < 1.
    pub z_abs: f64,
}

/// Closed-loop stability of one payload.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopStability {
    pub payload_kg: f64,
    pub stable: bool,
    /// Largest |z| of the poles (stability margin: 1 - this).
    pub max_z_abs: f64,
    /// Poles with |z| > 1e-9 (the others are dead-beat states of the filters), as s = ln(z)/Ts.
    pub poles: Vec<Pole>,
}

pub fn stability(cl: &ClosedLoop, payload_kg: f64) -> LoopStability {
    let zs = cl.poles_z();
    let max_z_abs = zs.iter().map(|z| z.norm()).fold(0.0, f64::max);
    let mut poles: Vec<Pole> = zs
        .iter()
        .filter(|z| z.norm() > 1e-9)
        .map(|z| {
            let s = z.ln() / TS;
            Pole { re: s.re, im: s.im, z_abs: z.norm() }
        })
        .collect();
    poles.sort_by(|a, b| b.re.total_cmp(&a.re).then(a.im.total_cmp(&b.im)));
    LoopStability { payload_kg, stable: max_z_abs < 1.0, max_z_abs, poles }
}

/// Closed-loop stability for each payload in `payloads_kg` (same arm, sensors, gains).
#[allow(clippy::too_many_arguments)]
pub fn sweep(
    preset: crate::params::PlantPreset,
    arm: &crate::params::ArmParams,
    sensors: &crate::params::SensorParams,
    inertia_kgm2: f64,
    kind: ControllerKind,
    gains: &Gains,
    design: &DesignModel,
    payloads_kg: &[f64],
) -> Result<Vec<LoopStability>, ParamError> {
    payloads_kg
        .iter()
        .map(|&m| {
            let payload = crate::params::Payload { mass_kg: m, inertia_kgm2 };
            payload.validate()?;
            let model = ModalModel::new(preset, arm, sensors, &payload);
            Ok(stability(&ClosedLoop::new(&model, kind, gains, design, arm.nk())?, m))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{ControllerKind, DesignModel, Gains};
    use crate::experiment::ExperimentSpec;

    /// Gains at the edges of their ranges (a subnormal Kc and Kp) make a matrix the QR
    /// iteration would chew on forever; the analysis must answer, not hang.
    #[test]
    fn degenerate_gains_give_an_answer() {
        let spec = ExperimentSpec::default();
        let model = spec.model();
        for g in [
            Gains { kc: 5e-324, kp: Some(5e-324), kv: Some(0.0), ..Gains::default() },
            Gains { kc: 100.0, df: 100.0, alpha_hat: 0.1, beta: 5e-324, ..Gains::default() },
        ] {
            for kind in [ControllerKind::Irc, ControllerKind::Pd, ControllerKind::IrcClassic] {
                let cl = ClosedLoop::new(&model, kind, &g, &DesignModel::default(), spec.arm.nk()).unwrap();
                let s = stability(&cl, 0.0);
                assert!(!s.poles.is_empty());
            }
        }
    }
}
