use rt_core::controller::*;
use rt_core::params::*;
use rt_core::runner::*;
fn main() {
    for plant in [PlantPreset::Table1, PlantPreset::Eq24] {
        for m in [0.0, 0.3] {
            for c in [ControllerKind::Pd, ControllerKind::Irc, ControllerKind::IrcClassic] {
                let spec = ExperimentSpec {
                    controller: c,
                    payload: Payload::new(m),
                    duration_s: 8.0,
                    plant,
                    ..Default::default()
                };
                let r = run_experiment(&spec).unwrap();
                let mm = r.metrics;
                eprintln!("{plant:?} M={m} {c:?}: ts={:?} os={:.2}% ssm={:.2e} sst={:.2e} rv={:.2e} pg={:.3} pv={:.2} sat={:.3}", mm.settling_time_s, mm.overshoot_pct, mm.steady_state_error_m_rad, mm.steady_state_error_t_rad, mm.residual_vibration_rms_rad, mm.peak_gamma_c_nm, mm.peak_voltage_v, mm.saturated_s);
            }
        }
    }
}
