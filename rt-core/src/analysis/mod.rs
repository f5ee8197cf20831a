//! Analysis of the arm and the loop: modes, Eq. (23), closed-loop poles, frequency
//! responses (Fig. 6), FRF estimation from records (Fig. 5).
//!
//! Everything here works on the same [`ModalModel`] and the same discretised [`Controller`]
//! that the simulator runs, so the poles and responses describe the loop that really runs
//! (ZOH plant, Tustin filters, backward-difference velocity, 300 Hz gauge filter), not an
//! idealised continuous one. Friction, quantisation and saturation are left out: this is
//! the loop linearised about rest.

pub mod closed_loop;
pub mod eq23;
pub mod frf;
pub mod identify;
pub mod multisine;
pub mod periodic;
pub mod tune;
pub mod welch;

use crate::model::ModalModel;

/// One mode as the API reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeInfo {
    pub frequency_hz: f64,
    pub damping_ratio: f64,
    /// Residue of G2 = Gamma_coup/theta_m in Eq. (24)'s form, N m/rad.
    pub residue: f64,
}

/// The modes of the arm for the model's payload.
pub fn modes(model: &ModalModel) -> Vec<ModeInfo> {
    model
        .modes
        .iter()
        .map(|m| ModeInfo { frequency_hz: m.frequency_hz(), damping_ratio: m.zeta, residue: m.residue() })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{ArmParams, Payload, PlantPreset, SensorParams, EQ24_OMEGA_SQ};

    fn model(m: f64) -> ModalModel {
        ModalModel::new(PlantPreset::Table1, &ArmParams::default(), &SensorParams::default(), &Payload::new(m))
    }

    #[test]
    fn table1_modes_within_3_percent_of_eq24_poles() {
        let ms = modes(&model(0.0));
        for (i, w2) in EQ24_OMEGA_SQ.iter().enumerate() {
            let f24 = w2.sqrt() / std::f64::consts::TAU;
            let rel = (ms[i].frequency_hz - f24).abs() / f24;
            assert!(
                rel < 0.03,
                "mode {}: {} Hz vs Eq. 24's {f24} Hz ({:.1} %)",
                i + 1,
                ms[i].frequency_hz,
                100.0 * rel
            );
        }
    }

    #[test]
    fn payload_lowers_every_frequency() {
        let mut prev = modes(&model(0.0));
        for m in [0.05, 0.1, 0.2, 0.3] {
            let cur = modes(&model(m));
            for (a, b) in cur.iter().zip(&prev) {
                assert!(a.frequency_hz < b.frequency_hz, "M_P {m}: {} !< {}", a.frequency_hz, b.frequency_hz);
            }
            prev = cur;
        }
    }
}
