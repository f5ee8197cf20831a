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
    run_with_model(spec, &spec.model(), sink)
}

/// [`run_with`] on `model`, which must be `spec.model()` (a caller running many experiments
/// on one arm builds it once). The spec is validated here too.
pub fn run_with_model(
    spec: &ExperimentSpec,
    model: &crate::model::ModalModel,
    mut sink: impl FnMut(&Sample) -> bool,
) -> Result<DerivedGains, ParamError> {
    spec.validate()?;
    let mut arm = SimArm::from_model(model, &spec.arm, &spec.sensors, spec.seed, DEFAULT_SUBSTEPS);
    let mut pipe = Pipeline::new(spec, model)?;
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
