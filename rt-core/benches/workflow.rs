//! The paper's workflow, timed (issue 15; goal: each under 1 s on this machine):
//!
//! * identification of a 120 s noise record: Welch H1 of theta_m -> Gamma_c (8192-sample
//!   segments) and the 3-mode vector fit (the record's simulation is not timed);
//! * a tune over a 40 x 40 Kc x Df grid at 4 payloads with the simulated verification of
//!   the best candidates (5 by damping, 5 by decay rate, each at 0 and 0.3 kg).
//!
//! Prints min / median / max over the runs. `cargo bench -p rt-core --bench workflow`.
#![allow(clippy::print_stdout)]

use std::time::Instant;

use rt_core::analysis::identify::{fit_g2, Sensor};
use rt_core::analysis::tune::{tune, TuneSpec};
use rt_core::analysis::welch::h1;
use rt_core::controller::ControllerKind;
use rt_core::experiment::ExperimentSpec;
use rt_core::params::TS;
use rt_core::runner::run_experiment;
use rt_core::trajectory::TrajectorySpec;

fn stats(name: &str, mut t: Vec<f64>) {
    t.sort_by(f64::total_cmp);
    println!(
        "| {name} | {:.1} | {:.1} | {:.1} | {} |",
        t[0] * 1e3,
        t[t.len() / 2] * 1e3,
        t[t.len() - 1] * 1e3,
        t.len()
    );
}

fn main() {
    let spec = ExperimentSpec {
        controller: ControllerKind::Pd,
        trajectory: TrajectorySpec::Noise { rms_rad: 0.02, f_lo_hz: 0.3, f_hi_hz: 25.0 },
        duration_s: 120.0,
        ..ExperimentSpec::default()
    };
    let run = run_experiment(&spec).unwrap();
    let u: Vec<f64> = run.samples.iter().map(|s| s.theta_m).collect();
    let y: Vec<f64> = run.samples.iter().map(|s| s.gamma_c).collect();
    let model = spec.model();
    let sensor = Sensor { gauge_gain: model.gauge_gain, filter_wc: model.filter_wc };
    println!("| benchmark | min ms | median ms | max ms | runs |");
    println!("|---|---|---|---|---|");
    let mut times = Vec::new();
    for _ in 0..20 {
        let t0 = Instant::now();
        let est = h1(&u, &y, 1.0 / TS, 8192).unwrap();
        let fit = fit_g2(&est.frequency_hz, &est.h, &est.coherence, [0.3, 25.0], 3, &sensor).unwrap();
        std::hint::black_box(fit);
        times.push(t0.elapsed().as_secs_f64());
    }
    stats("identify a 120 s record (Welch H1 + 3-mode vector fit)", times);
    let t = TuneSpec {
        base: ExperimentSpec::default(),
        kc: [0.1, 4.0],
        df: [0.2, 4.0],
        points: 40,
        payloads: vec![0.0, 0.1, 0.2, 0.3],
        verify_payloads: vec![0.0, 0.3],
        modes: 2,
        margin: 1e-4,
        min_decay: None,
        verify: 5,
        alpha_beta: false,
    };
    let mut times = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        std::hint::black_box(tune(&t).unwrap());
        times.push(t0.elapsed().as_secs_f64());
    }
    stats("tune 40 x 40 Kc x Df at 4 payloads + 10 candidates simulated at 2 payloads", times);
}
