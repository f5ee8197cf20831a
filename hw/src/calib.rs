//! From the node's raw numbers to SI units: the rig's calibration (`[[rigs]]` keys
//! `encoder_counts_per_rev`, `gauge_nm_per_code`, `gauge_offset_code`).

use rt_core::signals::Measurement;

/// How a rig's encoder counts and strain-ADC codes become radians and newton metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Encoder counts per joint revolution (after quadrature and the gear).
    pub encoder_counts_per_rev: f64,
    /// Coupling torque per strain-ADC code, N m.
    pub gauge_nm_per_code: f64,
    /// The ADC code at zero torque.
    pub gauge_offset_code: f64,
}

impl Default for Calibration {
    /// The Table I rig as the simulator models it: a 1024-line encoder (4096 counts) before a
    /// 50:1 gear, and a 2 V/(N m) bridge into a 12-bit +-10 V ADC.
    fn default() -> Self {
        Self { encoder_counts_per_rev: 204_800.0, gauge_nm_per_code: 20.0 / 4096.0 / 2.0, gauge_offset_code: 0.0 }
    }
}

impl Calibration {
    /// The calibration that matches a simulated arm exactly (what the emulator's arm uses).
    pub fn of_sim(rad_per_count: f64, nm_per_code: f64) -> Self {
        Self {
            encoder_counts_per_rev: std::f64::consts::TAU / rad_per_count,
            gauge_nm_per_code: nm_per_code,
            gauge_offset_code: 0.0,
        }
    }

    /// Checks every field; the error names the field and its allowed range.
    pub fn validate(&self) -> Result<(), crate::HwError> {
        if !(self.encoder_counts_per_rev.is_finite() && (16.0..=1e9).contains(&self.encoder_counts_per_rev)) {
            return Err(crate::HwError::invalid(
                "encoder_counts_per_rev",
                format!("must be in [16, 1e9], got {}", self.encoder_counts_per_rev),
            ));
        }
        let g = self.gauge_nm_per_code.abs();
        if !(g.is_finite() && (1e-9..=1.0).contains(&g)) {
            return Err(crate::HwError::invalid(
                "gauge_nm_per_code",
                format!("|value| must be in [1e-9, 1] N m per code, got {}", self.gauge_nm_per_code),
            ));
        }
        if !(self.gauge_offset_code.is_finite() && self.gauge_offset_code.abs() <= 8_388_608.0) {
            return Err(crate::HwError::invalid(
                "gauge_offset_code",
                format!("must be in [-2^23, 2^23], got {}", self.gauge_offset_code),
            ));
        }
        Ok(())
    }

    /// The measurement in SI units.
    pub fn convert(&self, encoder: i32, strain: i32) -> Measurement {
        Measurement {
            theta_m: f64::from(encoder) * std::f64::consts::TAU / self.encoder_counts_per_rev,
            gamma_c: (f64::from(strain) - self.gauge_offset_code) * self.gauge_nm_per_code,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_matches_the_simulated_arm() {
        let arm = rt_core::sim::SimArm::new(
            rt_core::params::PlantPreset::Table1,
            &rt_core::params::ArmParams::default(),
            &rt_core::params::SensorParams::default(),
            &rt_core::params::Payload::default(),
            3,
        )
        .unwrap();
        let (rad, nm) = arm.calibration();
        let c = Calibration::of_sim(rad, nm);
        let d = Calibration::default();
        assert!((c.encoder_counts_per_rev - d.encoder_counts_per_rev).abs() < 1e-6);
        assert_eq!(c.gauge_nm_per_code, d.gauge_nm_per_code);
        let m = d.convert(51_200, -100);
        assert!((m.theta_m - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((m.gamma_c + 100.0 * d.gauge_nm_per_code).abs() < 1e-15);
        assert!(d.validate().is_ok());
        let bad = Calibration { encoder_counts_per_rev: 0.0, ..d };
        assert!(bad.validate().unwrap_err().to_string().starts_with("encoder_counts_per_rev"));
    }
}
