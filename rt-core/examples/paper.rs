//! Runs the paper's experiment (Sec. V) headless on the simulated `table1` arm, with the
//! inner loop alone (`pd`) and with the IRC, at 0 and 0.3 kg, and prints the metrics as
//! JSON lines. `cargo run --release -p rt-core --example paper`.
#![allow(clippy::print_stdout)]

use rt_core::controller::ControllerKind;
use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::runner::run_experiment;

fn opt(v: Option<f64>) -> String {
    v.map_or("null".into(), |x| format!("{x}"))
}

fn main() {
    for m in [0.0, 0.3] {
        for c in [ControllerKind::Pd, ControllerKind::Irc] {
            let spec =
                ExperimentSpec { controller: c, payload: Payload::new(m), duration_s: 8.0, ..Default::default() };
            let r = run_experiment(&spec).expect("the paper's experiment is valid");
            let x = r.metrics;
            println!(
                "{{\"controller\":\"{}\",\"payload_kg\":{m},\"settling_time_s\":{},\"overshoot_pct\":{},\
                 \"steady_state_error_m_rad\":{},\"steady_state_error_t_rad\":{},\"residual_vibration_rms_rad\":{},\
                 \"peak_gamma_c_nm\":{},\"peak_voltage_v\":{},\"saturated_s\":{},\"observer_error_rms_rad\":{}}}",
                c.as_str(),
                opt(x.settling_time_s),
                x.overshoot_pct,
                x.steady_state_error_m_rad,
                x.steady_state_error_t_rad,
                x.residual_vibration_rms_rad,
                x.peak_gamma_c_nm,
                x.peak_voltage_v,
                x.saturated_s,
                opt(x.observer_error_rms_rad),
            );
        }
    }
}
