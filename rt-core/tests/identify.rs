//! Identification of the simulated arm from a noise experiment (Fig. 5 -> Eq. 24): the modes
//! and residues vector fitting finds in the Welch FRF of theta_m -> Gamma_c, against the
//! rt-core model the simulation runs.

use rt_core::analysis::identify::{fit_g2, Sensor};
use rt_core::analysis::welch::h1;
use rt_core::controller::ControllerKind;
use rt_core::experiment::ExperimentSpec;
use rt_core::params::{Payload, TS};
use rt_core::runner::run_experiment;
use rt_core::trajectory::TrajectorySpec;

fn identify(mass: f64) {
    let spec = ExperimentSpec {
        controller: ControllerKind::Pd,
        trajectory: TrajectorySpec::Noise { rms_rad: 0.02, f_lo_hz: 0.3, f_hi_hz: 25.0 },
        payload: Payload::new(mass),
        duration_s: 120.0,
        ..ExperimentSpec::default()
    };
    let run = run_experiment(&spec).unwrap();
    let u: Vec<f64> = run.samples.iter().map(|s| s.theta_m).collect();
    let y: Vec<f64> = run.samples.iter().map(|s| s.gamma_c).collect();
    let est = h1(&u, &y, 1.0 / TS, 8192).unwrap();
    let model = spec.model();
    let sensor = Sensor { gauge_gain: model.gauge_gain, filter_wc: model.filter_wc };
    let fit = fit_g2(&est.frequency_hz, &est.h, &est.coherence, [0.3, 25.0], 3, &sensor).unwrap();
    eprintln!("M_P {mass}: fit error {:.4}, J_res {:.5} (model {:.5})", fit.error, fit.feedthrough, model.j_res);
    for (f, m) in fit.modes.iter().zip(&model.modes) {
        eprintln!(
            "  {:.4} Hz (model {:.4}), zeta {:.4} ({:.4}), r {:.4} ({:.4}), confidence {:.2}",
            f.frequency_hz(),
            m.frequency_hz(),
            f.zeta,
            m.zeta,
            f.residue,
            m.residue(),
            f.confidence()
        );
    }
    for (i, (f, m)) in fit.modes.iter().zip(&model.modes).enumerate() {
        let df = (f.omega - m.omega).abs() / m.omega;
        let dr = (f.residue - m.residue()).abs() / m.residue();
        assert!(df < 0.02, "M_P {mass} mode {}: {} vs {} Hz", i + 1, f.frequency_hz(), m.frequency_hz());
        assert!(dr < 0.15, "M_P {mass} mode {}: residue {} vs {}", i + 1, f.residue, m.residue());
    }
}

#[test]
fn identification_recovers_the_modes_without_payload() {
    identify(0.0);
}

#[test]
fn identification_recovers_the_modes_with_the_largest_payload() {
    identify(0.3);
}
