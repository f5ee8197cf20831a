//! Identification of the arm from a stored record: the G2 FRF (theta_m -> Gamma_c) fitted by
//! vector fitting (rt-core `analysis::identify`), stored as a model with its uncertainty and
//! a verdict. A periodic record (the multisine of `POST /api/v1/analysis/identification-design`)
//! is averaged period by period, fitted with weights from the spread between periods, its
//! order chosen by the data, each mode given confidence intervals (rt-core
//! `analysis::multisine`); a noise record (the paper's input) goes through Welch's H1 and is
//! judged by what its segments cannot resolve. An unreliable model says why and what to do.

use rt_core::analysis::identify::{fit_g2, FittedMode, Sensor, MAX_FIT_MODES};
use rt_core::analysis::multisine::{self, ModeEstimate, Reason, RecordFacts};
use rt_core::analysis::periodic;
use rt_core::params::TS;
use rt_core::trajectory::{multisine_lines, TrajectorySpec};

use super::frf::{band_of, load_signals, record_frf};
use super::WorkflowError;
use crate::dto::{ExperimentRequest, FittedModeDto, IdentifiedModelDto, IdentifyRequest, ReasonDto, SignalDto};
use crate::store::{ExperimentRow, Store};

/// How every model is made, as the answer says.
pub const METHOD: &str = "vector fitting (Gustavsen and Semlyen) of G2 = Gamma_c/theta_m, Welch H1 FRF, the strain \
                          bridge's gain and 300 Hz Butterworth divided out";
/// The same for a periodic record.
pub const METHOD_PERIODIC: &str =
    "vector fitting of G2 = Gamma_c/theta_m weighted by 1/std of the period-averaged FRF, \
                                   the order chosen by the data, 95 % intervals from the jackknife over periods \
                                   widened by the method's floor (0.01 % in frequency, 2 % in damping), the strain \
                                   bridge divided out";

/// A fitted mode as the answer gives it, with its intervals where the record gave them.
fn mode_dto(m: &FittedMode, e: Option<&ModeEstimate>) -> FittedModeDto {
    FittedModeDto {
        frequency_hz: m.frequency_hz(),
        omega_rad_s: m.omega,
        damping_ratio: m.zeta,
        residue: m.residue,
        b1: m.b1,
        confidence: m.confidence(),
        coherence: m.coherence,
        local_error: m.local_error,
        frequency_ci_hz: e.map(|e| e.frequency_ci_hz),
        damping_ci: e.map(|e| e.damping_ci),
        snr_db: e.map(|e| 10.0 * e.snr.max(1e-300).log10()),
    }
}

fn reason(r: &Reason) -> ReasonDto {
    ReasonDto {
        code: r.code.into(),
        mode: r.mode.map(|m| m as u32),
        message: r.message.clone(),
        advice: r.advice.clone(),
    }
}

/// Fits and stores a model of the arm from record `row`, for `owner`.
pub async fn identify(
    store: &Store,
    row: &ExperimentRow,
    r: &IdentifyRequest,
    owner: &str,
) -> Result<IdentifiedModelDto, WorkflowError> {
    let modes = r.modes.unwrap_or_else(crate::dto::defaults::identify_modes) as usize;
    if !(1..=MAX_FIT_MODES).contains(&modes) {
        return Err(WorkflowError::invalid(
            "modes",
            format!("must be an integer in [1, {MAX_FIT_MODES}], got {modes}"),
        ));
    }
    let nyquist = 0.5 / TS;
    let record_band = band_of(row);
    for (field, v) in [("f_min_hz", r.f_min_hz), ("f_max_hz", r.f_max_hz)] {
        if let Some(v) = v {
            if !(v.is_finite() && v > 0.0 && v <= nyquist) {
                return Err(WorkflowError::invalid(field, format!("must be in (0, {nyquist}] Hz, got {v}")));
            }
        }
    }
    // The two ends in either order.
    let (lo, hi) = (r.f_min_hz.unwrap_or(record_band[0]), r.f_max_hz.unwrap_or(record_band[1]).min(nyquist));
    let (lo, hi) = (lo.min(hi), lo.max(hi));
    if hi <= lo {
        return Err(WorkflowError::Unfit(format!(
            "the band to fit, {lo}-{hi} Hz (from the request and experiment {}'s trajectory), is empty: give f_min_hz \
             and f_max_hz",
            row.id
        )));
    }
    let req: ExperimentRequest = serde_json::from_str(&row.request)
        .map_err(|e| WorkflowError::invalid("experiment", format!("its stored request does not parse: {e}")))?;
    let spec = req.spec();
    let model = spec.model();
    let sensor = Sensor { gauge_gain: model.gauge_gain, filter_wc: model.filter_wc };
    let predicted: Vec<f64> = model.modes.iter().take(3).map(|m| m.frequency_hz()).collect();
    if let TrajectorySpec::Multisine { .. } = spec.trajectory {
        let mut dto =
            identify_periodic(store, row, &req, &spec.trajectory, [lo, hi], modes, sensor, predicted, owner).await?;
        return store_model(store, row, &mut dto).await.map(|()| dto);
    }
    let frf = record_frf(store, row, SignalDto::ThetaM, SignalDto::GammaC, r.nperseg).await?;
    let est = frf.est.clone();
    let fit = tokio::task::spawn_blocking(move || {
        fit_g2(&est.frequency_hz, &est.h, &est.coherence, [lo, hi], modes, &sensor)
    })
    .await
    .map_err(|e| WorkflowError::invalid("experiment", format!("the fit failed: {e}")))?
    .map_err(|e| WorkflowError::Unfit(format!("{}: {}", e.field, e.reason)))?;
    let bin = 1.0 / (TS * frf.nperseg as f64);
    let reasons = multisine::assess_welch(&fit, &frf.est.frequency_hz, &frf.est.coherence, bin, [lo, hi], &predicted);
    let mut dto = IdentifiedModelDto {
        id: 0,
        experiment: row.id,
        rig: row.rig.clone(),
        payload: req.payload,
        owner: owner.to_string(),
        created_at: String::new(),
        method: METHOD.into(),
        modes: fit.modes.iter().map(|m| mode_dto(m, None)).collect(),
        feedthrough_kgm2: fit.feedthrough,
        fit_error: fit.error,
        band_hz: [lo, hi],
        points: fit.points as u32,
        nperseg: frf.nperseg as u32,
        segments: frf.est.segments as u32,
        estimator: "welch".into(),
        periods: None,
        level: None,
        misfit: None,
        misfit_by_order: Vec::new(),
        noise_floor_db: None,
        reliable: reasons.is_empty(),
        reasons: reasons.iter().map(reason).collect(),
    };
    store_model(store, row, &mut dto).await?;
    Ok(dto)
}

async fn store_model(store: &Store, row: &ExperimentRow, dto: &mut IdentifiedModelDto) -> Result<(), WorkflowError> {
    let json = serde_json::to_string(&dto).map_err(|e| WorkflowError::invalid("experiment", e.to_string()))?;
    dto.id = store.insert_model(row.id, &dto.owner, json).await?;
    let (_, _, at, _) = store.model(dto.id).await?.ok_or_else(|| WorkflowError::NotFound("model".into()))?;
    dto.created_at = at;
    Ok(())
}

/// A periodic record: whole periods after the fade-in averaged, the fit and its verdict.
#[allow(clippy::too_many_arguments)]
async fn identify_periodic(
    store: &Store,
    row: &ExperimentRow,
    req: &ExperimentRequest,
    trajectory: &TrajectorySpec,
    band: [f64; 2],
    modes: usize,
    sensor: Sensor,
    predicted: Vec<f64>,
    owner: &str,
) -> Result<IdentifiedModelDto, WorkflowError> {
    let TrajectorySpec::Multisine { f_lo_hz, f_hi_hz, period_s, settle_s, focus_hz, .. } = *trajectory else {
        return Err(WorkflowError::invalid("experiment", "not a multisine record"));
    };
    let (u, y) = load_signals(store, row, SignalDto::ThetaM, SignalDto::GammaC).await?;
    let saturated_s = row
        .metrics
        .as_deref()
        .and_then(|m| serde_json::from_str::<serde_json::Value>(m).ok())
        .and_then(|m| m["saturated_s"].as_f64())
        .unwrap_or(0.0);
    let lines = multisine_lines(f_lo_hz, f_hi_hz, period_s, &focus_hz);
    let id = row.id;
    let (period, skip) = ((period_s / TS).round() as usize, (settle_s / TS).round() as usize);
    let out = tokio::task::spawn_blocking(move || {
        let sp = periodic::spectra(&u, &y, 1.0 / TS, period, skip, &lines)?;
        multisine::identify(&sp, band, &sensor, modes, &predicted, RecordFacts { saturated_s })
    })
    .await
    .map_err(|e| WorkflowError::invalid("experiment", format!("the fit failed: {e}")))?
    .map_err(|e| WorkflowError::Unfit(format!("experiment {id}: {}: {}", e.field, e.reason)))?;
    let fit = &out.fit;
    Ok(IdentifiedModelDto {
        id: 0,
        experiment: row.id,
        rig: row.rig.clone(),
        payload: req.payload,
        owner: owner.to_string(),
        created_at: String::new(),
        method: METHOD_PERIODIC.into(),
        modes: out.modes.iter().map(|e| mode_dto(&e.mode, Some(e))).collect(),
        feedthrough_kgm2: fit.feedthrough,
        fit_error: fit.error,
        band_hz: band,
        points: fit.points as u32,
        nperseg: 0,
        segments: 0,
        estimator: "periodic".into(),
        periods: Some(out.periods as u32),
        level: Some(out.level),
        misfit: Some(out.misfit),
        misfit_by_order: out.misfit_by_order.clone(),
        noise_floor_db: Some(10.0 * out.noise_floor.max(1e-300).log10()),
        reliable: out.reliable,
        reasons: out.reasons.iter().map(reason).collect(),
    })
}

/// A stored model and its owner.
pub async fn load(store: &Store, id: i64) -> Result<IdentifiedModelDto, WorkflowError> {
    let Some((_, _, at, json)) = store.model(id).await? else {
        return Err(WorkflowError::NotFound(format!("no model {id}")));
    };
    let mut m: IdentifiedModelDto = serde_json::from_str(&json).map_err(|e| {
        WorkflowError::Store(crate::store::StoreError::Corrupt { id, what: "model", detail: e.to_string() })
    })?;
    m.id = id;
    m.created_at = at;
    if !m.reliable && m.reasons.is_empty() {
        // Made before models were judged (issue 26): not trusted until identified again.
        m.reasons.push(ReasonDto {
            code: "unjudged".into(),
            mode: None,
            message: "made before the gateway judged its models".into(),
            advice: "identify the record again".into(),
        });
    }
    Ok(m)
}

/// Fills a request's `{"identified": ID}` plant with the stored model (the caller must be
/// its owner or staff), so that the request, and the record made from it, carry the plant
/// they run on. Presets pass unchanged.
pub async fn resolve(
    store: &Store,
    plant: &mut crate::dto::PlantSpecDto,
    who: &crate::auth::Principal,
) -> Result<(), WorkflowError> {
    if let crate::dto::PlantSpecDto::Identified(r) = plant {
        if r.identified < 1 {
            return Err(WorkflowError::invalid(
                "plant.identified",
                format!("must be a model id (a positive integer), got {}", r.identified),
            ));
        }
        let m = load(store, r.identified).await.map_err(|e| match e {
            WorkflowError::NotFound(_) => WorkflowError::NotFound(format!("plant: no model {}", r.identified)),
            e => e,
        })?;
        if !who.owns_or_staff(&m.owner) {
            return Err(WorkflowError::Forbidden(format!("plant: model {} belongs to another user", r.identified)));
        }
        r.model = Some((&m).into());
    }
    Ok(())
}
