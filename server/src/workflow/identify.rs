//! Identification of the arm from a stored record: the G2 FRF (theta_m -> Gamma_c) fitted by
//! vector fitting (rt-core `analysis::identify`), stored as a model with its fit's quality.

use rt_core::analysis::identify::{fit_g2, Sensor, MAX_FIT_MODES};
use rt_core::params::TS;

use super::frf::{band_of, record_frf};
use super::WorkflowError;
use crate::dto::{ExperimentRequest, FittedModeDto, IdentifiedModelDto, IdentifyRequest, SignalDto};
use crate::store::{ExperimentRow, Store};

/// How every model is made, as the answer says.
pub const METHOD: &str = "vector fitting (Gustavsen and Semlyen) of G2 = Gamma_c/theta_m, Welch H1 FRF, the strain \
                          bridge's gain and 300 Hz Butterworth divided out";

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
    let frf = record_frf(store, row, SignalDto::ThetaM, SignalDto::GammaC, r.nperseg).await?;
    let req: ExperimentRequest = serde_json::from_str(&row.request)
        .map_err(|e| WorkflowError::invalid("experiment", format!("its stored request does not parse: {e}")))?;
    let spec = req.spec();
    let model = spec.model();
    let sensor = Sensor { gauge_gain: model.gauge_gain, filter_wc: model.filter_wc };
    let est = frf.est.clone();
    let fit = tokio::task::spawn_blocking(move || {
        fit_g2(&est.frequency_hz, &est.h, &est.coherence, [lo, hi], modes, &sensor)
    })
    .await
    .map_err(|e| WorkflowError::invalid("experiment", format!("the fit failed: {e}")))?
    .map_err(|e| WorkflowError::Unfit(format!("{}: {}", e.field, e.reason)))?;
    let mut dto = IdentifiedModelDto {
        id: 0,
        experiment: row.id,
        rig: row.rig.clone(),
        payload: req.payload,
        owner: owner.to_string(),
        created_at: String::new(),
        method: METHOD.into(),
        modes: fit
            .modes
            .iter()
            .map(|m| FittedModeDto {
                frequency_hz: m.frequency_hz(),
                omega_rad_s: m.omega,
                damping_ratio: m.zeta,
                residue: m.residue,
                b1: m.b1,
                confidence: m.confidence(),
                coherence: m.coherence,
                local_error: m.local_error,
            })
            .collect(),
        feedthrough_kgm2: fit.feedthrough,
        fit_error: fit.error,
        band_hz: [lo, hi],
        points: fit.points as u32,
        nperseg: frf.nperseg as u32,
        segments: frf.est.segments as u32,
    };
    let json = serde_json::to_string(&dto).map_err(|e| WorkflowError::invalid("experiment", e.to_string()))?;
    dto.id = store.insert_model(row.id, owner, json).await?;
    let (_, _, at, _) = store.model(dto.id).await?.ok_or_else(|| WorkflowError::NotFound("model".into()))?;
    dto.created_at = at;
    Ok(dto)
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
