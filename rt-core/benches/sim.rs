//! Criterion benchmarks for rt-core (issue: rt-core reproduced).
//!
//! * `experiment_5s_irc`: the whole headless run of a 5 s IRC experiment (2 500 ticks):
//!   model build, observer design, the ticks, metrics. Target <= 2 ms.
//! * `ticks_5s_irc`: the 2 500 ticks alone (plant + sensors + controller + observer).
//! * `controller_tick`: one controller step (inner + outer loop). Target <= 1 us.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use rt_core::controller::{Controller, ControllerKind, DesignModel, Gains};
use rt_core::experiment::{ExperimentSpec, Pipeline};
use rt_core::runner::run_experiment;
use rt_core::signals::{Measurement, Reference};
use rt_core::sim::{SimArm, DEFAULT_SUBSTEPS};

fn bench(c: &mut Criterion) {
    let spec = ExperimentSpec::default();
    c.bench_function("experiment_5s_irc", |b| b.iter(|| black_box(run_experiment(black_box(&spec)).unwrap())));

    let model = spec.model();
    let arm0 = SimArm::from_model(&model, &spec.arm, &spec.sensors, spec.seed, DEFAULT_SUBSTEPS);
    let pipe0 = Pipeline::new(&spec, &model).unwrap();
    c.bench_function("ticks_5s_irc", |b| {
        b.iter_batched_ref(
            || (arm0.clone(), pipe0.clone()),
            |(arm, pipe)| {
                let mut acc = 0.0;
                for seq in 0..2500 {
                    let m = arm.measure();
                    let (r, cmd) = pipe.control(seq, &m);
                    let v = arm.apply(cmd.voltage);
                    acc += pipe.finish(seq, &m, &r, &cmd, v, 0.0).theta_t_est;
                }
                acc
            },
            criterion::BatchSize::SmallInput,
        )
    });

    let mut ctl = Controller::new(ControllerKind::Irc, &Gains::default(), &DesignModel::default()).unwrap();
    let mut k = 0u32;
    c.bench_function("controller_tick", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let x = f64::from(k % 1000) * 1e-4;
            let m = Measurement { theta_m: x, gamma_c: 0.1 - x };
            let r = Reference { theta: 0.5, dtheta: x, ddtheta: -x };
            black_box(ctl.step(black_box(&m), black_box(&r)))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
