//! The simulation's and the controller's cost (issue: rt-core reproduced). Prints a table;
//! no assertions. `cargo bench -p rt-core --bench sim [-- --seconds 3]`
//!
//! * `experiment_5s_irc`: the whole headless run of a 5 s IRC experiment (2 500 ticks):
//!   model build, observer design, the ticks, metrics. Target <= 2 ms.
//! * `model_build`, `observer_design`: the two parts of a run that depend only on the arm
//!   (the gateway's batch workers build them once per arm: `runner::Prepared`).
//! * `ticks_5s_irc`: the 2 500 ticks alone (plant + sensors + controller + observer).
//! * `controller_tick`: one controller step (inner + outer loop). Target <= 1 us.
//!
//! Each is run in batches for about `--seconds` (default 3) after a warm-up; the table
//! gives the min / median / max over the batches of the time per iteration. A plain timing
//! loop rather than criterion: criterion's dependencies changed the features of crates the
//! gateway shares, so the test build and the release build could not share them.
#![allow(clippy::print_stdout)]

use std::hint::black_box;
use std::time::{Duration, Instant};

use rt_core::controller::{Controller, ControllerKind, DesignModel, Gains};
use rt_core::experiment::{ExperimentSpec, Pipeline};
use rt_core::runner::run_experiment;
use rt_core::signals::{Measurement, Reference};
use rt_core::sim::{SimArm, DEFAULT_SUBSTEPS};

/// `--seconds N` from the command line, or 3.
fn seconds() -> f64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter().position(|x| x == "--seconds").and_then(|i| a.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(3.0)
}

/// Times `f` (one iteration) in batches of `batch` for about `budget`; ns per iteration of
/// each batch, sorted.
fn time(budget: Duration, batch: u32, mut f: impl FnMut()) -> Vec<f64> {
    let warm = Instant::now();
    while warm.elapsed() < budget / 10 {
        f();
    }
    let mut per = Vec::new();
    let start = Instant::now();
    while start.elapsed() < budget || per.len() < 5 {
        let t0 = Instant::now();
        for _ in 0..batch {
            f();
        }
        per.push(t0.elapsed().as_nanos() as f64 / f64::from(batch));
    }
    per.sort_by(f64::total_cmp);
    per
}

fn row(name: &str, unit: &str, scale: f64, t: &[f64]) {
    let v = |x: f64| x / scale;
    println!(
        "| `{name}` | {:.3} | {:.3} | {:.3} | {unit} | {} |",
        v(t[0]),
        v(t[t.len() / 2]),
        v(t[t.len() - 1]),
        t.len()
    );
}

fn main() {
    let budget = Duration::from_secs_f64(seconds());
    println!("| benchmark | min | median | max | unit | batches |");
    println!("|---|---|---|---|---|---|");

    let spec = ExperimentSpec::default();
    let t = time(budget, 20, || {
        black_box(run_experiment(black_box(&spec)).expect("the default experiment runs"));
    });
    row("experiment_5s_irc", "ms", 1e6, &t);

    let t = time(budget, 20, || {
        black_box(black_box(&spec).model());
    });
    row("model_build", "ms", 1e6, &t);
    let model = spec.model();
    let t = time(budget, 20, || {
        black_box(rt_core::observer::Observer::new(black_box(&model), &spec.arm, &spec.sensors));
    });
    row("observer_design", "ms", 1e6, &t);
    let arm0 = SimArm::from_model(&model, &spec.arm, &spec.sensors, spec.seed, DEFAULT_SUBSTEPS);
    let pipe0 = Pipeline::new(&spec, &model).expect("the default pipeline");
    // The copies are made outside the timing, as criterion's `iter_batched_ref` did.
    let t = {
        let mut per = Vec::new();
        let start = Instant::now();
        while start.elapsed() < budget || per.len() < 5 {
            let (mut arm, mut pipe) = (arm0.clone(), pipe0.clone());
            let t0 = Instant::now();
            let mut acc = 0.0;
            for seq in 0..2500 {
                let m = arm.measure();
                let (r, cmd) = pipe.control(seq, &m);
                let v = arm.apply(cmd.voltage);
                acc += pipe.finish(seq, &m, &r, &cmd, v, 0.0).theta_t_est;
            }
            black_box(acc);
            per.push(t0.elapsed().as_nanos() as f64);
        }
        per.sort_by(f64::total_cmp);
        per
    };
    row("ticks_5s_irc", "ms", 1e6, &t);

    let mut ctl = Controller::new(ControllerKind::Irc, &Gains::default(), &DesignModel::default())
        .expect("the default controller");
    let mut k = 0u32;
    let t = time(budget, 100_000, || {
        k = k.wrapping_add(1);
        let x = f64::from(k % 1000) * 1e-4;
        let m = Measurement { theta_m: x, gamma_c: 0.1 - x };
        let r = Reference { theta: 0.5, dtheta: x, ddtheta: -x };
        black_box(ctl.step(black_box(&m), black_box(&r)));
    });
    row("controller_tick", "ns", 1.0, &t);
}
