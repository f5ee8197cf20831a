use rt_core::controller::*;
use rt_core::params::*;
use rt_core::runner::*;
fn env(k: &str) -> Option<f64> {
    std::env::var(k).ok().map(|v| v.parse().unwrap())
}
fn main() {
    let m: f64 = std::env::args().nth(1).unwrap().parse().unwrap();
    let mut spec =
        ExperimentSpec { payload: Payload::new(m), duration_s: env("DUR").unwrap_or(12.0), ..Default::default() };
    if let Some(c) = env("COUL") {
        spec.arm.coulomb_nm = c;
        spec.arm.stiction_nm = c * env("SR").unwrap_or(4.0 / 3.0);
    }
    if let Some(c) = env("NOISE") {
        spec.sensors.gauge_noise_v = c;
    }
    if let Some(c) = env("BITS") {
        spec.sensors.adc_bits = c as u32;
    }
    if let Some(c) = env("VPN") {
        spec.sensors.gauge_v_per_nm = c;
    }
    if let Some(c) = env("CTL") {
        spec.controller = [ControllerKind::Pd, ControllerKind::Irc, ControllerKind::IrcClassic][c as usize];
    }
    let r = run_experiment(&spec).unwrap();
    let every = env("EVERY").unwrap_or(100.0) as usize;
    for s in r.samples.iter().step_by(every) {
        eprintln!(
            "{:.2} ref={:.4} mref={:.5} m={:.6} t={:.6} est={:.6} g={:.4} v={:.3}",
            s.t,
            s.theta_t_ref,
            s.theta_m_ref,
            s.theta_m - 0.5,
            s.theta_t - 0.5,
            s.theta_t_est - 0.5,
            s.gamma_c,
            s.voltage
        );
    }
    eprintln!("{:?}", r.metrics);
}
