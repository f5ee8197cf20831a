//! The simulated arm: the modal plant with friction, the sensors and the actuator.
//!
//! One [`SimArm::apply`] advances simulated time by exactly one tick (Ts), whatever the wall
//! clock did, so paced and unpaced runs give the same samples. Inside the tick the linear
//! part is propagated exactly (zero-order hold, matrix exponential computed once), in
//! `substeps` pieces so that the joint friction, the one nonlinearity, is re-evaluated every
//! Ts/substeps. Friction is a Karnopp stick-slip model with a Stribeck curve: inside a small
//! velocity band the joint sticks while the torque that would move it stays below the
//! break-away level, and is then held exactly still.
//!
//! Nothing here allocates after construction.

use crate::error::ParamError;
use crate::kernel::{self, Bias};
use crate::model::ModalModel;
use crate::params::{ArmParams, Payload, PlantPreset, SensorParams, TS};
use crate::rng::Rng;
use crate::signals::Measurement;

/// Simulation ground truth (not available on the real rig).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    pub theta_m: f64,
    pub dtheta_m: f64,
    pub theta_t: f64,
    pub gamma_coup: f64,
}

/// Velocity band inside which the joint may stick, rad/s.
const STICK_BAND: f64 = 2e-3;
/// Default substeps per tick (0.5 ms each).
pub const DEFAULT_SUBSTEPS: usize = 4;

/// exp(-r2), with the value it rounds to past the double's range given at once: libm's
/// exp takes a slow path for a result that underflows, which a joint moving at speed (far
/// out on the Stribeck curve) hits on every substep. exp(-x) is +0.0 from x = 745.2 on.
#[inline]
fn stribeck_decay(r2: f64) -> f64 {
    if r2 > UNDERFLOWS {
        0.0
    } else {
        (-r2).exp()
    }
}

/// Past this, exp(-x) rounds to +0.0 (the smallest double is 2^-1074, about e^-744.4).
const UNDERFLOWS: f64 = 750.0;

/// One sample in the sensors' own units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawReading {
    /// Encoder count (joint side, after quadrature), floor of the angle.
    pub counts: i64,
    /// Strain-bridge ADC code, two's complement.
    pub code: i32,
}

/// Simulated flexible arm with instrumentation.
#[derive(Debug, Clone)]
pub struct SimArm {
    substeps: usize,
    /// Column-major Phi (n x n) over one substep, and the input column.
    phi: Vec<f64>,
    gam: Vec<f64>,
    x: Vec<f64>,
    tmp: Vec<f64>,
    /// theta'' = acc . x + acc_b tau (continuous time), for the stick test.
    acc: Vec<f64>,
    acc_b: f64,
    /// State change per unit of joint-velocity change from an impulsive joint torque
    /// (b / b[1]): an inelastic stop of the joint also jolts the link, consistently.
    jolt: Vec<f64>,
    c_gamma: Vec<f64>,
    d_gamma: f64,
    c_tip: Vec<f64>,
    filter: usize,
    last_tau: f64,
    // friction
    coulomb: f64,
    stiction: f64,
    stribeck: f64,
    // actuator
    nk: f64,
    v_max: f64,
    dac_lsb: f64,
    // sensors
    enc_rad_per_count: f64,
    adc_lsb_v: f64,
    adc_range_v: f64,
    v_per_nm: f64,
    noise_v: f64,
    rng: Rng,
    ticks: u64,
    fault: Option<&'static str>,
}

impl SimArm {
    pub fn new(
        preset: PlantPreset,
        arm: &ArmParams,
        sensors: &SensorParams,
        payload: &Payload,
        seed: u64,
    ) -> Result<Self, ParamError> {
        arm.validate()?;
        sensors.validate()?;
        payload.validate()?;
        let model = ModalModel::new(preset, arm, sensors, payload);
        Ok(Self::from_model(&model, arm, sensors, seed, DEFAULT_SUBSTEPS))
    }

    pub fn from_model(model: &ModalModel, arm: &ArmParams, sensors: &SensorParams, seed: u64, substeps: usize) -> Self {
        kernel::prepare();
        let ss = model.state_space();
        let n = ss.a.nrows();
        let h = TS / substeps as f64;
        let (phi, gam) = ss.discretize(h);
        // nalgebra stores column-major already: Phi's columns one after the other.
        let phi_cm: Vec<f64> = phi.iter().copied().collect();
        let mut acc: Vec<f64> = ss.a.row(1).iter().copied().collect();
        acc[1] = 0.0; // the stick test is made at zero velocity
        let adc_levels = (1u64 << sensors.adc_bits) as f64;
        let dac_levels = (1u64 << sensors.dac_bits) as f64;
        Self {
            substeps,
            phi: phi_cm,
            gam: gam.iter().copied().collect(),
            x: vec![0.0; n],
            tmp: vec![0.0; n],
            acc,
            acc_b: ss.b[1],
            jolt: ss.b.iter().map(|v| v / ss.b[1]).collect(),
            c_gamma: ss.c_gamma.iter().copied().collect(),
            d_gamma: ss.d_gamma,
            c_tip: ss.c_tip.iter().copied().collect(),
            filter: ss.filter,
            last_tau: 0.0,
            coulomb: arm.coulomb_nm,
            stiction: arm.stiction_nm,
            stribeck: arm.stribeck_rad_s,
            nk: arm.nk(),
            v_max: arm.v_max,
            dac_lsb: 2.0 * arm.v_max / dac_levels,
            enc_rad_per_count: std::f64::consts::TAU / (sensors.encoder_cpr as f64 * arm.gear),
            adc_lsb_v: 2.0 * sensors.adc_range_v / adc_levels,
            adc_range_v: sensors.adc_range_v,
            v_per_nm: sensors.gauge_v_per_nm,
            noise_v: sensors.gauge_noise_v,
            rng: Rng::new(seed),
            ticks: 0,
            fault: None,
        }
    }

    /// Samples the encoder and the strain bridge (12-bit bipolar ADC, mid-tread).
    pub fn measure(&mut self) -> Measurement {
        let raw = self.measure_raw();
        let (rad_per_count, nm_per_code) = self.calibration();
        Measurement { theta_m: raw.counts as f64 * rad_per_count, gamma_c: f64::from(raw.code) * nm_per_code }
    }

    /// The same sample as [`SimArm::measure`], as the sensors give it: an encoder count and an
    /// ADC code (what a rig's I/O node sends; the rig emulator uses this).
    pub fn measure_raw(&mut self) -> RawReading {
        let counts = (self.x[0] / self.enc_rad_per_count).floor();
        let v = self.x[self.filter] * self.v_per_nm + self.noise_v * self.rng.gaussian();
        let half = self.adc_range_v / self.adc_lsb_v; // 2048 for 12 bits
        let code = (v / self.adc_lsb_v).round().clamp(-half, half - 1.0);
        RawReading { counts: counts as i64, code: code as i32 }
    }

    /// Joint radians per encoder count and coupling N m per ADC code: the calibration that
    /// turns [`SimArm::measure_raw`] into [`SimArm::measure`].
    pub fn calibration(&self) -> (f64, f64) {
        (self.enc_rad_per_count, self.adc_lsb_v / self.v_per_nm)
    }

    /// The voltage the DAC and amplifier really deliver for a command.
    pub fn actuate(&self, v_cmd: f64) -> f64 {
        let v = if v_cmd.is_nan() { 0.0 } else { v_cmd.clamp(-self.v_max, self.v_max) };
        let half = self.v_max / self.dac_lsb;
        (v / self.dac_lsb).round().clamp(-half, half - 1.0) * self.dac_lsb
    }

    /// Applies `v_cmd` for one tick and advances simulated time by Ts. Returns the voltage
    /// applied (after saturation and DAC quantisation).
    pub fn apply(&mut self, v_cmd: f64) -> f64 {
        let v = self.actuate(v_cmd);
        let torque = self.nk * v;
        for _ in 0..self.substeps {
            self.substep(torque);
        }
        self.ticks += 1;
        if !self.x.iter().all(|v| v.is_finite()) {
            self.fault = Some("simulation diverged");
        }
        v
    }

    /// Torque the friction would have to supply to keep the joint still.
    fn holding_torque(&self, motor: f64) -> f64 {
        motor + self.acc.iter().zip(&self.x).map(|(a, x)| a * x).sum::<f64>() / self.acc_b
    }

    /// Stops the joint dead (an inelastic impact), with the link's reaction to it.
    fn stop_joint(&mut self) {
        let dw = -self.x[1];
        for (x, j) in self.x.iter_mut().zip(&self.jolt) {
            *x += j * dw;
        }
    }

    fn substep(&mut self, motor: f64) {
        let omega = self.x[1];
        let mut held = None;
        let friction = if omega.abs() < STICK_BAND && self.holding_torque(motor).abs() <= self.stiction {
            held = Some(self.x[0]);
            self.stop_joint();
            self.holding_torque(motor)
        } else if omega.abs() < STICK_BAND {
            self.stiction.copysign(self.holding_torque(motor))
        } else {
            let r = omega / self.stribeck;
            (self.coulomb + (self.stiction - self.coulomb) * stribeck_decay(r * r)).copysign(omega)
        };
        let tau = motor - friction;
        // x' = gam tau + Phi x, each row's terms added in the row's order (gam tau first,
        // then column 0, 1, ...): the numbers of a row-by-row loop, bit for bit, in a copy
        // of the product compiled for this n (issue 30: it was a fifth of a batch job's CPU).
        kernel::affine(&mut self.tmp, &self.phi, &self.x, &self.gam, tau, Bias::First);
        std::mem::swap(&mut self.x, &mut self.tmp);
        if let Some(theta) = held {
            // The holding torque was exact at the start of the substep; remove its drift.
            self.stop_joint();
            self.x[0] = theta;
        }
        self.last_tau = tau;
    }

    pub fn truth(&self) -> Truth {
        let dot = |c: &[f64]| c.iter().zip(&self.x).map(|(a, b)| a * b).sum::<f64>();
        Truth {
            theta_m: self.x[0],
            dtheta_m: self.x[1],
            theta_t: dot(&self.c_tip),
            gamma_coup: dot(&self.c_gamma) + self.d_gamma * self.last_tau,
        }
    }

    /// Simulated time, s: exactly ticks x Ts.
    pub fn time(&self) -> f64 {
        self.ticks as f64 * TS
    }

    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Joint torque per volt, n K.
    pub fn nk(&self) -> f64 {
        self.nk
    }

    /// A numerical fault (non-finite state), if one happened.
    pub fn fault(&self) -> Option<&'static str> {
        self.fault
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shortcut gives exp's own value everywhere, bit for bit: below the threshold it is
    /// exp, and from there on exp is +0.0 (the whole range up to it checked in small steps,
    /// and huge and infinite arguments).
    #[test]
    fn the_stribeck_shortcut_is_exps_value() {
        let mut x = UNDERFLOWS - 10.0;
        while x < 1e4 {
            assert_eq!(stribeck_decay(x).to_bits(), (-x).exp().to_bits(), "x = {x}");
            x += if x < UNDERFLOWS + 10.0 { 1e-3 } else { 1.0 };
        }
        for x in [0.0, 1e-300, 1.0, 700.0, 745.0, 745.2, 1e300, f64::MAX, f64::INFINITY] {
            assert_eq!(stribeck_decay(x).to_bits(), (-x).exp().to_bits(), "x = {x}");
        }
        assert_eq!((-UNDERFLOWS).exp().to_bits(), 0.0f64.to_bits());
    }

    fn arm(seed: u64) -> SimArm {
        SimArm::new(PlantPreset::Table1, &ArmParams::default(), &SensorParams::default(), &Payload::default(), seed)
            .unwrap()
    }

    #[test]
    fn below_breakaway_the_joint_does_not_move() {
        let mut a = arm(1);
        let v = 0.5 * ArmParams::default().stiction_nm / a.nk();
        for _ in 0..500 {
            a.apply(v);
        }
        assert_eq!(a.truth().theta_m, 0.0);
    }

    #[test]
    fn above_breakaway_it_accelerates_at_the_rigid_rate() {
        let mut a = arm(1);
        let p = ArmParams::default();
        let v = 2.0;
        for _ in 0..250 {
            a.apply(v);
        }
        // Rigid estimate over 0.5 s: (nKV - Coulomb) / (J0 + J_b), the link follows slowly.
        let j = p.j0 + crate::beam::beam_modes(&p, &Payload::default()).j_b;
        let w_rigid = (p.nk() * a.actuate(v) - p.coulomb_nm) / j * 0.5;
        let w = a.truth().dtheta_m;
        assert!((w - w_rigid).abs() < 0.1 * w_rigid, "omega {w} vs rigid {w_rigid}");
    }

    #[test]
    fn actuator_saturates_and_quantises() {
        let a = arm(1);
        assert_eq!(a.actuate(25.0), 10.0 - 20.0 / 4096.0);
        assert_eq!(a.actuate(-25.0), -10.0);
        assert_eq!(a.actuate(f64::NAN), 0.0);
        assert!((a.actuate(1.0) - 1.0).abs() <= 20.0 / 4096.0 / 2.0);
    }
}
