//! The stability gate: Eq. (23) and the closed-loop poles over the payload range decide
//! whether a design may run, and why not.

use rt_core::analysis::{closed_loop, eq23};
use rt_core::controller::ControllerKind;
use rt_core::error::ParamError;
use rt_core::experiment::ExperimentSpec;

use crate::dto::{ClosedLoopDto, StabilityDto};

/// The verdict on a design: Eq. (23) and the closed-loop poles over the payload range.
pub fn stability(spec: &ExperimentSpec, range: [f64; 2], points: u32) -> Result<StabilityDto, ParamError> {
    let e = eq23::check(&spec.gains);
    let model = spec.model();
    let at = closed_loop::stability(
        &closed_loop::ClosedLoop::new(&model, spec.controller, &spec.gains, &spec.design, spec.arm.nk())?,
        spec.payload.mass_kg,
    );
    let n = points.max(2);
    let payloads: Vec<f64> =
        (0..n).map(|k| range[0] + (range[1] - range[0]) * f64::from(k) / f64::from(n - 1)).collect();
    let sweep = closed_loop::sweep(
        spec.plant,
        &spec.arm,
        &spec.sensors,
        spec.payload.inertia_kgm2,
        spec.controller,
        &spec.gains,
        &spec.design,
        &payloads,
    )?;
    Ok(StabilityDto { eq23: e.into(), closed_loop: ClosedLoopDto::new(&at, &sweep) })
}

/// Why a design is refused, if it is.
pub fn refusal(spec: &ExperimentSpec, s: &StabilityDto) -> Option<String> {
    let mut why = Vec::new();
    // Eq. (23) is the outer loop's condition; the inner loop alone has none.
    if spec.controller != ControllerKind::Pd && !s.eq23.holds {
        match s.eq23.alpha_interval {
            Some([lo, hi]) => why.push(format!(
                "Eq. (23) fails: with these alpha_hat, beta, kc, df, alpha must be in ({lo:.5}, {hi:.5}), got {}",
                spec.gains.alpha
            )),
            None => why.push("Eq. (23) fails for every alpha with these alpha_hat, beta, kc, df".to_string()),
        }
    }
    if !s.closed_loop.stable {
        let worst: Vec<String> =
            s.closed_loop.sweep.iter().filter(|p| !p.stable).map(|p| format!("{:.2}", p.payload_kg)).collect();
        why.push(format!(
            "the closed loop is unstable (largest |z| = {:.4} at the requested payload; unstable at payloads [{}] kg)",
            s.closed_loop.max_z_abs,
            worst.join(", ")
        ));
    }
    (!why.is_empty()).then(|| why.join("; "))
}
