//! The headless runner: one simulated experiment as plain library code.
//!
//! Parameters in, samples and metrics out, deterministic for a seed. The server's batch
//! jobs and `rig-gateway run` call this; the real-time loop runs the same
//! [`crate::experiment::Pipeline`].

use crate::controller::DerivedGains;
use crate::error::ParamError;
use crate::experiment::{ExperimentSpec, Pipeline};
use crate::metrics::{self, Metrics};
use crate::sample::Sample;
use crate::sim::{SimArm, DEFAULT_SUBSTEPS};

/// The result of one headless run.
#[derive(Debug, Clone)]
pub struct ExperimentRun {
    pub samples: Vec<Sample>,
    pub metrics: Metrics,
    pub derived: DerivedGains,
}

/// Runs one simulated experiment to the end.
pub fn run_experiment(spec: &ExperimentSpec) -> Result<ExperimentRun, ParamError> {
    spec.validate()?;
    let mut samples = Vec::with_capacity(spec.ticks() as usize);
    let derived = run_with(spec, |s| {
        samples.push(*s);
        true
    })?;
    let metrics = metrics::compute(&samples, spec.trajectory.target());
    Ok(ExperimentRun { samples, metrics, derived })
}

/// Runs one simulated experiment, handing each sample to `sink` as it is made; the run
/// stops early when `sink` returns false (cancellation).
pub fn run_with(spec: &ExperimentSpec, sink: impl FnMut(&Sample) -> bool) -> Result<DerivedGains, ParamError> {
    spec.validate()?;
    let model = spec.model();
    run_on(spec, &model, Pipeline::new(spec, &model)?, sink)
}

/// What every run on one arm shares: its modal model and the observer designed for it (a
/// Riccati solution). Both depend only on the plant, the arm, its sensors and the payload, so
/// a caller running many experiments on one arm builds them once (the gateway's batch
/// workers: `jobs/caches.rs`).
#[derive(Debug, Clone)]
pub struct Prepared {
    pub model: crate::model::ModalModel,
    /// Fresh: cloned for each run.
    pub observer: crate::observer::Observer,
}

impl Prepared {
    pub fn new(spec: &ExperimentSpec) -> Self {
        let model = spec.model();
        let observer = crate::observer::Observer::new(&model, &spec.arm, &spec.sensors);
        Self { model, observer }
    }
}

/// [`run_with`] on `prep`, which must be `Prepared::new` of a spec with this one's plant,
/// arm, sensors and payload. The same samples as `run_with`, bit for bit (tested).
pub fn run_with_prepared(
    spec: &ExperimentSpec,
    prep: &Prepared,
    sink: impl FnMut(&Sample) -> bool,
) -> Result<DerivedGains, ParamError> {
    spec.validate()?;
    run_on(spec, &prep.model, Pipeline::with_observer(spec, prep.observer.clone())?, sink)
}

/// The ticks of a validated spec on `model` with `pipe`.
fn run_on(
    spec: &ExperimentSpec,
    model: &crate::model::ModalModel,
    mut pipe: Pipeline,
    mut sink: impl FnMut(&Sample) -> bool,
) -> Result<DerivedGains, ParamError> {
    let mut arm = SimArm::from_model(model, &spec.arm, &spec.sensors, spec.seed, DEFAULT_SUBSTEPS);
    for seq in 0..spec.ticks() {
        let m = arm.measure();
        let theta_t = arm.truth().theta_t;
        let (r, cmd) = pipe.control(seq, &m);
        let applied = arm.apply(cmd.voltage);
        if !sink(&pipe.finish(seq, &m, &r, &cmd, applied, theta_t)) {
            break;
        }
    }
    Ok(spec.gains.derive(&spec.design))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `Prepared` made for another run on the same arm gives the samples `run_with` gives,
    /// bit for bit (the observer it lends is fresh every time).
    #[test]
    fn a_prepared_arm_gives_the_same_samples_bit_for_bit() {
        let first = ExperimentSpec { seed: 3, duration_s: 0.5, ..ExperimentSpec::default() };
        let prep = Prepared::new(&first);
        for seed in [3, 11, 12345] {
            let spec = ExperimentSpec { seed, ..first.clone() };
            let (mut a, mut b) = (Vec::new(), Vec::new());
            run_with(&spec, |s| {
                a.push(*s);
                true
            })
            .unwrap();
            run_with_prepared(&spec, &prep, |s| {
                b.push(*s);
                true
            })
            .unwrap();
            assert_eq!(a.len(), spec.ticks() as usize);
            assert!(a.iter().zip(&b).all(|(x, y)| format!("{x:?}") == format!("{y:?}")), "seed {seed}");
            assert_eq!(a.len(), b.len());
        }
    }
}
