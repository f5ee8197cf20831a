//! The analysis endpoints: the arm's modes, the stability verdict and the frequency
//! responses of a design, without running anything.

use axum::Json;
use rt_core::analysis::{frf, modes};
use rt_core::experiment::ExperimentSpec;
use rt_core::model::ModalModel;
use rt_core::params::{ArmParams, Payload, SensorParams, MAX_PAYLOAD_KG};
use serde::Deserialize;
use utoipa::IntoParams;

use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiJson, ApiQuery};
use crate::domain::ExperimentId;
use crate::dto::{
    ControllerDto, FrfDto, FrfRequest, GainsDto, ModeDto, ModelDto, PayloadDto, PlantDto, PlantSpecDto, StabilityDto,
    StabilityRequest,
};

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ModelQuery {
    /// table1 (default) or eq24.
    #[param(inline)]
    plant: Option<PlantDto>,
    /// Payload mass, kg, in [0, 0.3] (default 0).
    #[param(minimum = 0.0, maximum = 0.3, default = 0.0)]
    payload_kg: Option<f64>,
}

/// The arm's modes for a payload: frequency, damping and residue of Gamma_coup/theta_m.
#[utoipa::path(get, path = "/api/v1/model", tag = "analysis", params(ModelQuery),
    responses((status = 200, body = ModelDto),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn model(ApiQuery(q): ApiQuery<ModelQuery>) -> ApiResult<Json<ModelDto>> {
    let plant = q.plant.unwrap_or_default();
    let payload = Payload::new(q.payload_kg.unwrap_or(0.0));
    payload.validate().map_err(|e| ApiError::invalid("payload_kg", e.reason))?;
    let m = ModalModel::new(plant.into(), &ArmParams::default(), &SensorParams::default(), &payload);
    Ok(Json(ModelDto {
        plant,
        payload_kg: payload.mass_kg,
        modes: modes(&m)
            .into_iter()
            .map(|x| ModeDto { frequency_hz: x.frequency_hz, damping_ratio: x.damping_ratio, residue: x.residue })
            .collect(),
    }))
}

async fn analysis_spec(
    state: &crate::state::AppState,
    who: &crate::auth::Principal,
    controller: ControllerDto,
    gains: GainsDto,
    payload: PayloadDto,
    mut plant: PlantSpecDto,
) -> ApiResult<ExperimentSpec> {
    crate::workflow::identify::resolve(state.jobs.store(), &mut plant, who).await?;
    let spec = ExperimentSpec {
        controller: controller.into(),
        gains: gains.into(),
        payload: payload.into(),
        plant: (&plant).into(),
        ..ExperimentSpec::default()
    };
    spec.gains.validate()?;
    spec.payload.validate()?;
    Ok(spec)
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> ApiResult<T> {
    tokio::task::spawn_blocking(f).await.map_err(|e| ApiError::Internal(format!("analysis task: {e}")))
}

/// Eq. (23), the alpha interval it allows, and the closed-loop poles over the payload range.
#[utoipa::path(post, path = "/api/v1/analysis/stability", tag = "analysis", request_body = StabilityRequest,
    responses((status = 200, body = StabilityDto),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "The plant is another user's identified model"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "The plant names no identified model"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn stability(
    axum::extract::State(state): axum::extract::State<crate::state::AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
    ApiJson(r): ApiJson<StabilityRequest>,
) -> ApiResult<Json<StabilityDto>> {
    let spec = analysis_spec(&state, &p, r.controller, r.gains, r.payload, r.plant).await?;
    let range = r.payload_range_kg.unwrap_or([0.0, MAX_PAYLOAD_KG]);
    for (i, v) in range.iter().enumerate() {
        if !(v.is_finite() && (0.0..=MAX_PAYLOAD_KG).contains(v)) {
            return Err(ApiError::invalid(
                format!("payload_range_kg[{i}]"),
                format!("must be in [0, {MAX_PAYLOAD_KG}] kg, got {v}"),
            ));
        }
    }
    if range[0] > range[1] {
        return Err(ApiError::invalid("payload_range_kg", "must be [low, high] with low <= high"));
    }
    let points = r.points.unwrap_or_else(crate::dto::defaults::stability_points);
    if !(2..=31).contains(&points) {
        return Err(ApiError::invalid("points", format!("must be an integer in [2, 31], got {points}")));
    }
    let s = blocking(move || crate::jobs::validate::stability(&spec, range, points)).await??;
    Ok(Json(s))
}

/// Open- and closed-loop frequency responses and the attenuation of each mode (Fig. 6).
#[utoipa::path(post, path = "/api/v1/analysis/frf", tag = "analysis", request_body = FrfRequest,
    responses((status = 200, body = FrfDto),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "The plant is another user's identified model"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "The plant names no identified model"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn frf_route(
    axum::extract::State(state): axum::extract::State<crate::state::AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
    ApiJson(r): ApiJson<FrfRequest>,
) -> ApiResult<Json<FrfDto>> {
    let spec = analysis_spec(&state, &p, r.controller, r.gains, r.payload, r.plant).await?;
    let lo = r.f_min_hz.unwrap_or_else(crate::dto::defaults::frf_f_min_hz);
    let hi = r.f_max_hz.unwrap_or_else(crate::dto::defaults::frf_f_max_hz);
    if !(lo.is_finite() && (0.001..240.0).contains(&lo)) {
        return Err(ApiError::invalid("f_min_hz", format!("must be in [0.001, 240) Hz, got {lo}")));
    }
    if !(hi.is_finite() && hi > lo && hi <= 240.0) {
        return Err(ApiError::invalid("f_max_hz", format!("must be in (f_min_hz, 240] Hz, got {hi}")));
    }
    let points = r.points.unwrap_or_else(crate::dto::defaults::frf_points);
    if !(2..=2000).contains(&points) {
        return Err(ApiError::invalid("points", format!("must be an integer in [2, 2000], got {points}")));
    }
    let out = blocking(move || {
        let m = spec.model();
        frf::model_frf(&m, spec.controller, &spec.gains, &spec.design, spec.arm.nk(), lo, hi, points as usize)
    })
    .await??;
    Ok(Json(FrfDto {
        frequency_hz: out.frequency_hz,
        open_loop_db: out.open_loop_db,
        closed_loop_db: out.closed_loop_db,
        attenuation_db: out.attenuation_db,
        tip_dc_gain: out.tip_dc_gain,
    }))
}

/// A trajectory's reference and its derivatives, sampled (the new-experiment form's preview).
#[utoipa::path(post, path = "/api/v1/analysis/trajectory", tag = "analysis", request_body = crate::dto::TrajectoryRequest,
    responses((status = 200, body = crate::dto::TrajectoryPreviewDto),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn trajectory(
    ApiJson(r): ApiJson<crate::dto::TrajectoryRequest>,
) -> ApiResult<Json<crate::dto::TrajectoryPreviewDto>> {
    let duration = r.duration_s.unwrap_or_else(crate::dto::defaults::preview_duration_s);
    if !(duration > 0.0 && duration <= 600.0) {
        return Err(ApiError::invalid("duration_s", format!("must be in (0, 600] s, got {duration}")));
    }
    let points = r.points.unwrap_or_else(crate::dto::defaults::preview_points);
    if !(2..=2000).contains(&points) {
        return Err(ApiError::invalid("points", format!("must be an integer in [2, 2000], got {points}")));
    }
    let seed = r.seed.unwrap_or(1);
    if seed > i64::MAX as u64 {
        return Err(ApiError::invalid("seed", format!("must be an integer in [0, {}], got {seed}", i64::MAX)));
    }
    let spec: rt_core::trajectory::TrajectorySpec = r.trajectory.into();
    let tr = rt_core::trajectory::Trajectory::new(spec, seed).map_err(ApiError::from)?;
    let n = points as usize;
    let mut out = crate::dto::TrajectoryPreviewDto {
        t: Vec::with_capacity(n),
        theta: Vec::with_capacity(n),
        dtheta: Vec::with_capacity(n),
        ddtheta: Vec::with_capacity(n),
    };
    for i in 0..n {
        let t = duration * i as f64 / (n - 1) as f64;
        let r = tr.eval(t);
        out.t.push(t);
        out.theta.push(r.theta);
        out.dtheta.push(r.dtheta);
        out.ddtheta.push(r.ddtheta);
    }
    Ok(Json(out))
}

/// Identify the arm from a stored record (Fig. 5 -> Eq. 24): the FRF of theta_m -> Gamma_c
/// (G2) by Welch's H1, the strain bridge divided out, fitted by vector fitting with `modes`
/// lightly damped modes and a feed-through (the inertia of the modes left out). The model is
/// stored; the answer gives each mode's frequency, damping, residue (Eq. 24's numerator) and
/// confidence, and the fit's error.
#[utoipa::path(post, path = "/api/v1/analysis/identify", tag = "analysis", request_body = crate::dto::IdentifyRequest,
    responses((status = 201, body = crate::dto::IdentifiedModelDto, description = "The model, stored",
            headers(("location" = String, description = "The model's URL"))),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "The caller's analysis quota: one at a time, quotas.analyses_per_hour an hour",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Every analysis place is taken; retry"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "The record is not visible to the caller"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The experiment has not ended, or its record cannot give a model (too short, not excited, too few FRF points in the band: the detail says why)"),
        (status = 410, body = Problem, content_type = "application/problem+json", description = "Its samples were pruned"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "A storage fault")))]
pub async fn identify(
    axum::extract::State(state): axum::extract::State<crate::state::AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
    ApiJson(r): ApiJson<crate::dto::IdentifyRequest>,
) -> ApiResult<axum::response::Response> {
    use axum::response::IntoResponse;
    super::access::require(&p, crate::auth::Scope::ExperimentsWrite)?;
    let id = ExperimentId(r.experiment);
    let row = state.jobs.store().get(id).await?.ok_or_else(|| ApiError::NotFound(format!("no experiment {id}")))?;
    super::access::require_visible(&state, &p, &row.owner, id).await?;
    if !row.status.is_terminal() {
        return Err(ApiError::Conflict(format!(
            "experiment {id} is {}: identify it once it ends",
            row.status.as_str()
        )));
    }
    if row.status.as_str() != "succeeded" {
        // A tripped, cancelled or aborted record stops short: its model would not be the arm's.
        return Err(ApiError::Conflict(format!(
            "experiment {id} {}{}: identify a record that ran to its end",
            row.status.as_str(),
            row.error.as_deref().map(|e| format!(" ({e})")).unwrap_or_default()
        )));
    }
    let _place = state.jobs.heavy().enter(&p, "an identification").await?;
    let m = crate::workflow::identify::identify(state.jobs.store(), &row, &r, &p.name).await?;
    let loc = format!("/api/v1/models/{}", m.id);
    Ok((axum::http::StatusCode::CREATED, [(axum::http::header::LOCATION, loc)], Json(m)).into_response())
}

/// Design the identification experiment for an arm: a periodic multisine on the tip
/// reference under the IRC loop, its lines dense around the modes the model predicts for the
/// payload, its amplitude the largest the simulated record keeps within 40 % of the
/// amplifier's range and 30 % of the link and velocity limits. The answer is a request ready
/// for `POST /api/v1/experiments`, what the chosen length gives (stated before it runs) and
/// every length on offer; identify its record with `POST /api/v1/analysis/identify`.
#[utoipa::path(post, path = "/api/v1/analysis/identification-design", tag = "analysis",
    request_body = crate::dto::IdentificationDesignRequest,
    responses((status = 200, body = crate::dto::IdentificationDesignDto),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "The plant is another user's identified model"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "The plant names no identified model"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn identification_design(
    axum::extract::State(state): axum::extract::State<crate::state::AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
    ApiJson(mut r): ApiJson<crate::dto::IdentificationDesignRequest>,
) -> ApiResult<Json<crate::dto::IdentificationDesignDto>> {
    super::access::require(&p, crate::auth::Scope::ExperimentsWrite)?;
    if !state.jobs.rigs().contains_key(&r.rig) {
        let mut ids: Vec<&String> = state.jobs.rigs().keys().collect();
        ids.sort();
        return Err(ApiError::invalid("rig", format!("must be one of {ids:?}, got {:?}", r.rig)));
    }
    if r.seed > i64::MAX as u64 {
        return Err(ApiError::invalid("seed", format!("must be an integer in [0, {}], got {}", i64::MAX, r.seed)));
    }
    crate::workflow::identify::resolve(state.jobs.store(), &mut r.plant, &p).await?;
    let limits = state.config.limits;
    Ok(Json(blocking(move || crate::workflow::design::design(&r, &limits)).await??))
}

/// Path parameter: a model id. For the OpenAPI document only.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)]
pub struct ModelPath {
    /// Model id (positive integer).
    #[param(minimum = 1)]
    id: i64,
}

/// An identified model, as `POST /api/v1/analysis/identify` made it. Its owner and staff
/// may read it.
#[utoipa::path(get, path = "/api/v1/models/{id}", tag = "analysis", params(ModelPath),
    responses((status = 200, body = crate::dto::IdentifiedModelDto),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Another user's model"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such model")))]
pub async fn get_model(
    axum::extract::State(state): axum::extract::State<crate::state::AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
    axum::extract::Path(id): axum::extract::Path<String>,
) -> ApiResult<Json<crate::dto::IdentifiedModelDto>> {
    super::access::require(&p, crate::auth::Scope::ExperimentsRead)?;
    let id = id.parse::<i64>().ok().filter(|v| *v > 0).ok_or_else(|| ApiError::NotFound(format!("no model {id:?}")))?;
    let m = crate::workflow::identify::load(state.jobs.store(), id).await?;
    if !p.owns_or_staff(&m.owner) {
        return Err(ApiError::Forbidden(format!("model {id} belongs to another user")));
    }
    Ok(Json(m))
}

/// Propose IRC gains (Kc, Df) that damp the first modes most over the payload range, under
/// Eq. (23), a stability margin and a decay-rate floor, searched on a Kc x Df grid and
/// checked on the simulated arm. The answer names the model it designed on, the map it
/// searched (damping over Kc x Df, for a plot), the predicted attenuation per mode, and how
/// the proposal and the base gains fared in simulation.
#[utoipa::path(post, path = "/api/v1/analysis/tune", tag = "analysis", request_body = crate::dto::TuneRequest,
    responses((status = 200, body = crate::dto::TuneDto),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "The caller's analysis quota: one at a time, quotas.analyses_per_hour an hour",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Every analysis place is taken; retry"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "The plant is another user's identified model"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "The plant names no identified model"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "No point of the grid is feasible (the detail says what to widen)"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn tune(
    axum::extract::State(state): axum::extract::State<crate::state::AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
    ApiJson(mut r): ApiJson<crate::dto::TuneRequest>,
) -> ApiResult<Json<crate::dto::TuneDto>> {
    super::access::require(&p, crate::auth::Scope::ExperimentsWrite)?;
    crate::workflow::identify::resolve(state.jobs.store(), &mut r.plant, &p).await?;
    if let PlantSpecDto::Identified(i) = &r.plant {
        let m = crate::workflow::identify::load(state.jobs.store(), i.identified).await?;
        if !m.reliable && !r.allow_unreliable {
            let why: Vec<&str> = m.reasons.iter().map(|x| x.message.as_str()).collect();
            return Err(ApiError::invalid(
                "plant.identified",
                format!(
                    "model {} is marked unreliable ({}): identify the arm again as its reasons advise, or pass \
                     allow_unreliable: true to tune on it anyway",
                    i.identified,
                    why.join("; ")
                ),
            ));
        }
    }
    let _place = state.jobs.heavy().enter(&p, "a tune").await?;
    Ok(Json(crate::workflow::tune::tune(&r).await?))
}
