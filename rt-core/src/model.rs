//! The arm as a linear modal model, and its continuous-time state space.
//!
//! Both presets share one form (modal coordinates eta_i, see [`crate::beam`]):
//!
//!   J_e theta'' = tau - nu theta' + sum gamma_i (2 zeta_i omega_i eta_i' + omega_i^2 eta_i)
//!   eta_i''     = -gamma_i theta'' - 2 zeta_i omega_i eta_i' - omega_i^2 eta_i
//!   Gamma_coup  = J_res theta'' - sum gamma_i (2 zeta_i omega_i eta_i' + omega_i^2 eta_i)
//!   theta_t     = theta + sum tip_i eta_i                      (theta_m + w(L)/L)
//!
//! with J_e = J0 + J_res and tau = n K V - Gamma_f the torque at the joint. Then
//! G2 = Gamma_coup/theta_m = s^2 [J_res + sum gamma_i^2 (2 zeta omega s + omega^2)/(s^2 + 2 zeta omega s + omega^2)],
//! Eq. (8)'s form, whose residues r_i = gamma_i^2 omega_i^2 are Eq. (24)'s numerators.
//!
//! * `table1`: gamma_i, omega_i, tip_i from the finite-element link for the payload, J_res
//!   from the truncated modes, damping from Eq. (24).
//! * `identified`: a model fitted to a record (`analysis::identify`), used like `eq24`
//!   (scaled from the payload it was identified at; its feed-through is J_res).
//! * `eq24`: omega_i^2 and r_i of Eq. (24) (identified at M_P = 0; for another payload each is
//!   scaled by the ratio Table I's physics predicts between that payload and M_P = 0), J_res = 0,
//!   gamma_i = sqrt(r_i)/omega_i, and the tip deflection per mode taken from the physics
//!   (tip_i gamma_i is kept). Eq. (24) has no numerator damping term; this form carries
//!   2 zeta_i omega_i s in it, a change of under 1 % near each resonance.
//!
//! The strain bridge's 300 Hz Butterworth lives here too, in continuous time: its input is
//! the gauge torque `gauge_gain x Gamma_coup`, its output is what the ADC samples.

use nalgebra::{DMatrix, DVector};

use crate::beam::beam_modes;
use crate::params::{ArmParams, Payload, PlantPreset, SensorParams, EQ24_OMEGA_SQ, EQ24_RESIDUES};

/// One kept mode in the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModalTerm {
    pub omega: f64,
    pub zeta: f64,
    pub gamma: f64,
    pub tip: f64,
}

impl ModalTerm {
    /// Residue of G2 = Gamma_coup/theta_m in Eq. (24)'s form, N m/rad.
    pub fn residue(&self) -> f64 {
        self.gamma * self.gamma * self.omega * self.omega
    }
    pub fn frequency_hz(&self) -> f64 {
        self.omega / std::f64::consts::TAU
    }
}

/// The arm for one payload: what the simulator, the observer and the analysis all use.
#[derive(Debug, Clone, PartialEq)]
pub struct ModalModel {
    pub preset: PlantPreset,
    pub payload: Payload,
    /// J0 at the joint.
    pub j0: f64,
    /// Quasi-static inertia of the truncated modes.
    pub j_res: f64,
    pub nu: f64,
    pub modes: Vec<ModalTerm>,
    /// Strain-bridge calibration (measured = gain x true).
    pub gauge_gain: f64,
    /// Butterworth cut-off, rad/s.
    pub filter_wc: f64,
}

impl ModalModel {
    /// Builds the model. Parameters are assumed validated (see [`crate::ExperimentSpec`]).
    pub fn new(preset: PlantPreset, arm: &ArmParams, sensors: &SensorParams, payload: &Payload) -> Self {
        let phys = beam_modes(arm, payload);
        let n = arm.modes;
        let (j_res, modes) = match preset {
            PlantPreset::Table1 => {
                let modes = phys.modes[..n]
                    .iter()
                    .enumerate()
                    .map(|(i, m)| ModalTerm { omega: m.omega, zeta: arm.damping[i], gamma: m.gamma, tip: m.tip })
                    .collect();
                (phys.residual_inertia(n), modes)
            }
            PlantPreset::Eq24 => {
                let nominal = beam_modes(arm, &Payload::default());
                let modes = (0..n.min(3))
                    .map(|i| {
                        let (p, p0) = (phys.modes[i], nominal.modes[i]);
                        let w_ratio = p.omega / p0.omega;
                        let r_ratio = (p.gamma * p.omega).powi(2) / (p0.gamma * p0.omega).powi(2);
                        let omega = EQ24_OMEGA_SQ[i].sqrt() * w_ratio;
                        let gamma = (EQ24_RESIDUES[i] * r_ratio).sqrt() / omega;
                        ModalTerm { omega, zeta: arm.damping[i], gamma, tip: p.tip * p.gamma / gamma }
                    })
                    .collect();
                (0.0, modes)
            }
            PlantPreset::Identified(id) => {
                let at = beam_modes(arm, &Payload::new(id.payload_kg));
                let k = id.modes.min(phys.modes.len()).min(at.modes.len());
                let modes = (0..k)
                    .map(|i| {
                        let (p, p0) = (phys.modes[i], at.modes[i]);
                        let w_ratio = p.omega / p0.omega;
                        let r_ratio = (p.gamma * p.omega).powi(2) / (p0.gamma * p0.omega).powi(2);
                        let omega = id.omega[i] * w_ratio;
                        let gamma = (id.residue[i] * r_ratio).sqrt() / omega;
                        ModalTerm { omega, zeta: id.zeta[i], gamma, tip: p.tip * p.gamma / gamma }
                    })
                    .collect();
                (id.j_res, modes)
            }
        };
        Self {
            preset,
            payload: *payload,
            j0: arm.j0,
            j_res,
            nu: arm.nu,
            modes,
            gauge_gain: sensors.gauge_gain,
            filter_wc: std::f64::consts::TAU * sensors.filter_hz,
        }
    }

    /// Number of continuous states: hub (2), modes (2 each), Butterworth (2).
    pub fn states(&self) -> usize {
        4 + 2 * self.modes.len()
    }

    /// Continuous state space with input tau (joint torque, N m).
    pub fn state_space(&self) -> StateSpace {
        let n = self.states();
        let nm = self.modes.len();
        let je = self.j0 + self.j_res;
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut b = DVector::<f64>::zeros(n);
        a[(0, 1)] = 1.0;
        a[(1, 1)] = -self.nu / je;
        b[1] = 1.0 / je;
        // Modal "force" each mode exerts on the hub: gamma (2 zeta omega eta' + omega^2 eta).
        let mut modal_force = DVector::<f64>::zeros(n);
        for (i, m) in self.modes.iter().enumerate() {
            let (q, qd) = (2 + 2 * i, 3 + 2 * i);
            modal_force[q] = m.gamma * m.omega * m.omega;
            modal_force[qd] = m.gamma * 2.0 * m.zeta * m.omega;
        }
        for j in 0..n {
            a[(1, j)] += modal_force[j] / je;
        }
        let acc_row: DVector<f64> = a.row(1).transpose();
        for (i, m) in self.modes.iter().enumerate() {
            let (q, qd) = (2 + 2 * i, 3 + 2 * i);
            a[(q, qd)] = 1.0;
            for j in 0..n {
                a[(qd, j)] = -m.gamma * acc_row[j];
            }
            a[(qd, q)] -= m.omega * m.omega;
            a[(qd, qd)] -= 2.0 * m.zeta * m.omega;
            b[qd] = -m.gamma * b[1];
        }
        let c_gamma = &acc_row * self.j_res - &modal_force;
        let d_gamma = self.j_res * b[1];
        let mut c_tip = DVector::<f64>::zeros(n);
        c_tip[0] = 1.0;
        for (i, m) in self.modes.iter().enumerate() {
            c_tip[2 + 2 * i] = m.tip;
        }
        // Butterworth: f'' = wc^2 (g Gamma_coup - f) - sqrt(2) wc f'.
        let (f, fd) = (2 + 2 * nm, 3 + 2 * nm);
        let wc2 = self.filter_wc * self.filter_wc;
        a[(f, fd)] = 1.0;
        for j in 0..n {
            a[(fd, j)] = wc2 * self.gauge_gain * c_gamma[j];
        }
        a[(fd, f)] -= wc2;
        a[(fd, fd)] -= std::f64::consts::SQRT_2 * self.filter_wc;
        b[fd] = wc2 * self.gauge_gain * d_gamma;
        StateSpace { a, b, c_gamma, d_gamma, c_tip, filter: f }
    }
}

/// x' = A x + b tau; outputs are rows over x (plus feed-through for Gamma_coup).
#[derive(Debug, Clone)]
pub struct StateSpace {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    /// Gamma_coup (true) = c_gamma . x + d_gamma tau.
    pub c_gamma: DVector<f64>,
    pub d_gamma: f64,
    /// theta_t = c_tip . x.
    pub c_tip: DVector<f64>,
    /// Index of the Butterworth output (the measured coupling torque before the ADC).
    pub filter: usize,
}

impl StateSpace {
    /// Exact zero-order-hold discretisation over `h`: x+ = Phi x + gamma tau.
    pub fn discretize(&self, h: f64) -> (DMatrix<f64>, DVector<f64>) {
        let n = self.a.nrows();
        let mut aug = DMatrix::<f64>::zeros(n + 1, n + 1);
        aug.view_mut((0, 0), (n, n)).copy_from(&(&self.a * h));
        aug.view_mut((0, n), (n, 1)).copy_from(&(&self.b * h));
        let e = aug.exp();
        (e.view((0, 0), (n, n)).into_owned(), e.view((0, n), (n, 1)).column(0).into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq24_preset_reproduces_the_identified_poles_and_residues() {
        let m =
            ModalModel::new(PlantPreset::Eq24, &ArmParams::default(), &SensorParams::default(), &Payload::default());
        assert_eq!(m.modes.len(), 3);
        for (i, t) in m.modes.iter().enumerate() {
            assert!((t.omega * t.omega - EQ24_OMEGA_SQ[i]).abs() < 1e-9 * EQ24_OMEGA_SQ[i]);
            assert!((t.residue() - EQ24_RESIDUES[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn discretisation_of_a_pure_integrator_chain_is_exact() {
        let m =
            ModalModel::new(PlantPreset::Table1, &ArmParams::default(), &SensorParams::default(), &Payload::default());
        let ss = m.state_space();
        let (phi, _) = ss.discretize(1e-3);
        // theta row: theta+ = theta + h theta' + ... (first entries of the hub block).
        assert!((phi[(0, 0)] - 1.0).abs() < 1e-12);
        assert!((phi[(0, 1)] - 1e-3).abs() < 1e-6);
    }
}
