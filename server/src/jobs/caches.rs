//! What the jobs layer remembers between submissions of the same design or arm (issue 30):
//! the stability verdict (`admission.rs`) and the arm's model and observer design
//! (`batch.rs`). Both are pure functions of the request's plant, arm, sensors and payload
//! (and, for the verdict, its controller, gains and design model), so a class or a CI job
//! submitting one design many times computes each once.

use std::sync::Arc;

use rt_core::experiment::ExperimentSpec;

use crate::dto::StabilityDto;

/// The stability verdicts of the designs submitted lately. The verdict (Eq. 23, the closed
/// loop's poles and the payload sweep: eight models built, eight eigenvalue problems) depends
/// only on the plant, the arm, its sensors, the payload, the controller, its gains and the
/// design model, not on the trajectory, the seed or the duration, so a class or a CI job
/// submitting one design many times computes it once (issue 30: it was the larger part of a
/// batch job's admission).
#[derive(Debug, Default)]
pub(crate) struct StabilityCache(std::sync::Mutex<std::collections::HashMap<String, StabilityDto>>);

/// Designs remembered at most; the cache starts afresh when it is full.
const STABILITY_CACHE: usize = 256;

impl StabilityCache {
    /// Everything the verdict depends on, exactly (`{:?}` prints each f64 so that it reads
    /// back bit for bit).
    pub(super) fn key(spec: &ExperimentSpec, range: [f64; 2], points: u32) -> String {
        format!(
            "{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{range:?}|{points}",
            spec.plant, spec.arm, spec.sensors, spec.payload, spec.controller, spec.gains, spec.design
        )
    }

    pub(super) fn get(&self, key: &str) -> Option<StabilityDto> {
        self.0.lock().expect("stability cache").get(key).cloned()
    }

    pub(super) fn put(&self, key: String, s: StabilityDto) {
        let mut m = self.0.lock().expect("stability cache");
        if m.len() >= STABILITY_CACHE {
            m.clear();
        }
        m.insert(key, s);
    }
}

/// The arms of the batch runs lately: their modal model (the beam's modes) and observer
/// design (a Riccati solution), a few hundred microseconds each to build, depend only on the
/// plant, the arm, its sensors and the payload, so runs of one arm share them (issue 30).
#[derive(Debug, Default)]
pub(crate) struct Models(
    pub(super) std::sync::Mutex<std::collections::HashMap<String, Arc<rt_core::runner::Prepared>>>,
);

/// Arms remembered at most; the cache starts afresh when it is full.
pub(super) const MODELS: usize = 64;
