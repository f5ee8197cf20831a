//! `POST /api/v1/analysis/identification-design`: the identification experiment for an arm
//! (rt-core `analysis::multisine::design`), as a request ready to submit, with what each
//! length gives stated before it runs.

use rt_core::analysis::closed_loop;
use rt_core::analysis::multisine::{self, Quality};
use rt_core::controller::ControllerKind;
use rt_core::experiment::ExperimentSpec;
use rt_core::rt::SafetyLimits;
use rt_core::trajectory::TrajectorySpec;

use super::WorkflowError;
use crate::dto::{
    ControllerDto, DesignOptionDto, ExperimentRequest, IdentificationDesignDto, IdentificationDesignRequest,
    IdentificationQuality, TrajectoryDto,
};

/// Designs the experiment of `r` within `limits`.
pub fn design(
    r: &IdentificationDesignRequest,
    limits: &SafetyLimits,
) -> Result<IdentificationDesignDto, WorkflowError> {
    let base = ExperimentSpec {
        gains: r.gains.into(),
        payload: r.payload.into(),
        plant: (&r.plant).into(),
        seed: r.seed,
        ..ExperimentSpec::default()
    };
    base.gains.validate()?;
    base.payload.validate()?;
    // The experiment runs under the IRC loop with these gains: they must hold it stable.
    let cl =
        closed_loop::ClosedLoop::new(&base.model(), ControllerKind::Irc, &base.gains, &base.design, base.arm.nk())?;
    let at = closed_loop::stability(&cl, base.payload.mass_kg);
    if !at.stable {
        return Err(WorkflowError::invalid(
            "gains",
            format!(
                "the IRC loop the experiment runs under is unstable with these gains at {} kg (largest |z| {:.4}): \
                 identify with the paper's gains or tuned ones",
                base.payload.mass_kg, at.max_z_abs
            ),
        ));
    }
    let quality: Quality = r.quality.into();
    let (spec, d) = multisine::design(&base, quality, limits)?;
    let TrajectorySpec::Multisine { rms_rad, f_lo_hz, f_hi_hz, period_s, settle_s, focus_hz } = spec.trajectory else {
        return Err(WorkflowError::invalid("quality", "the design is not a multisine"));
    };
    let request = ExperimentRequest {
        rig: r.rig.clone(),
        controller: ControllerDto::Irc,
        gains: r.gains,
        trajectory: TrajectoryDto::Multisine {
            rms_rad,
            f_lo_hz,
            f_hi_hz,
            period_s,
            settle_s,
            focus_hz: crate::dto::Focus::from_slice(&focus_hz),
        },
        payload: r.payload,
        duration_s: spec.duration_s,
        plant: r.plant.clone(),
        seed: r.seed,
        pacing: r.pacing,
        owner: None,
        allow_unstable: false,
        twin: false,
    };
    let options = [IdentificationQuality::Quick, IdentificationQuality::Standard, IdentificationQuality::Thorough]
        .into_iter()
        .map(|q| {
            let (p, n, s) = Quality::from(q).plan();
            DesignOptionDto { quality: q, duration_s: s + n as f64 * p, promise: Quality::from(q).promise().into() }
        })
        .collect();
    Ok(IdentificationDesignDto {
        request,
        quality: r.quality,
        promise: quality.promise().into(),
        duration_s: d.duration_s,
        period_s,
        periods: d.periods as u32,
        settle_s,
        lines: d.lines as u32,
        resolution_hz: d.resolution_hz,
        rms_rad,
        predicted_modes_hz: d.predicted_hz,
        options,
    })
}
