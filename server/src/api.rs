//! HTTP routes under `/api/v1` (DESIGN.md section 2), documented for the OpenAPI document.

use std::time::Duration;

use axum::extract::{Path, Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use rt_core::analysis::{frf, modes};
use rt_core::model::ModalModel;
use rt_core::params::{ArmParams, Payload, PlantPreset, SensorParams, MAX_PAYLOAD_KG};
use rt_core::runner::ExperimentSpec;
use serde::Deserialize;
use utoipa::{IntoParams, OpenApi};

use crate::dto::*;
use crate::error::{ApiError, ApiResult, Problem};
use crate::extract::ApiJson;
use crate::store::{ExperimentRow, ListFilter};
use crate::AppState;

pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/v1/experiments", post(submit).get(list))
        .route("/api/v1/experiments/{id}", get(get_one).delete(cancel))
        .route("/api/v1/experiments/{id}/samples", get(samples))
        .route("/api/v1/model", get(model))
        .route("/api/v1/analysis/stability", post(stability))
        .route("/api/v1/analysis/frf", post(frf_route))
        .route("/api/v1/rigs", get(rigs))
        .route("/api/v1/rigs/{id}/estop", post(estop))
        .route("/api/v1/rigs/{id}/clear-fault", post(clear_fault))
        .route("/api/v1/rigs/{id}/payload", axum::routing::put(set_payload))
        .route("/api/v1/openapi.json", get(openapi))
        .route("/api/v1/ws", get(crate::ws::handler))
        .route("/metrics", get(crate::prom::handler))
}

#[derive(Debug, OpenApi)]
#[openapi(
    info(
        title = "rig-gateway",
        description = "Remote experiments on a single-link flexible arm: the paper's IRC controller at 500 Hz, simulated or real."
    ),
    paths(submit, list, get_one, cancel, samples, model, stability, frf_route, rigs, estop, clear_fault, set_payload),
    components(schemas(
        Problem,
        ExperimentRequest,
        ExperimentView,
        ExperimentPage,
        AcceptedDto,
        StabilityRequest,
        FrfRequest,
        StabilityDto,
        FrfDto,
        ModelDto,
        RigView,
        RigActionDto,
        PayloadDto,
        SampleDto,
        crate::wire::Signals
    ))
)]
pub struct ApiDoc;

async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

fn parse_id(s: &str) -> ApiResult<i64> {
    s.parse::<i64>().ok().filter(|v| *v > 0).ok_or_else(|| ApiError::NotFound(format!("no experiment {s:?}")))
}

async fn load(state: &AppState, id: i64) -> ApiResult<ExperimentRow> {
    state.jobs.store().get(id).await?.ok_or_else(|| ApiError::NotFound(format!("no experiment {id}")))
}

/// The API's view of a stored experiment (also served over Zenoh).
pub async fn view_of(state: &AppState, row: ExperimentRow) -> ApiResult<ExperimentView> {
    let history = state.jobs.store().history(row.id).await?;
    let live = state.jobs.handle(row.id);
    let progress = match (&live, row.status) {
        (_, Status::Succeeded) => 1.0,
        (Some(h), _) => h.progress.load(std::sync::atomic::Ordering::Relaxed) as f64 / h.ticks.max(1) as f64,
        (None, _) => row.sample_count as f64 / row.ticks.max(1) as f64,
    };
    let internal = |e: serde_json::Error| ApiError::Internal(format!("stored JSON: {e}"));
    Ok(ExperimentView {
        id: row.id,
        rig: row.rig.clone(),
        owner: row.owner.clone(),
        status: row.status,
        progress: progress.min(1.0),
        queue_position: state.jobs.position(row.id),
        eta_s: state.jobs.eta(row.id),
        created_at: row.created_at.clone(),
        started_at: row.started_at.clone(),
        finished_at: row.finished_at.clone(),
        request: serde_json::from_str(&row.request).map_err(internal)?,
        derived: serde_json::from_str(&row.derived).map_err(internal)?,
        stability: serde_json::from_str(&row.stability).map_err(internal)?,
        metrics: row.metrics.as_deref().map(serde_json::from_str).transpose().map_err(internal)?,
        timing: row.timing.as_deref().map(serde_json::from_str).transpose().map_err(internal)?,
        error: row.error.clone(),
        sample_count: row.sample_count,
        status_history: history
            .into_iter()
            .map(|(status, at, detail)| StatusChangeDto { status, at, detail })
            .collect(),
        links: LinksDto::new(row.id),
    })
}

/// Submit an experiment.
#[utoipa::path(post, path = "/api/v1/experiments", request_body = ExperimentRequest,
    responses((status = 202, body = AcceptedDto, description = "Queued"),
        (status = 400, body = Problem, description = "Malformed JSON"),
        (status = 409, body = Problem, description = "Payload differs from the rig's mounted one (realtime)"),
        (status = 413, body = Problem), (status = 415, body = Problem),
        (status = 422, body = Problem, description = "A field is invalid, or the design is unstable")))]
async fn submit(State(state): State<AppState>, ApiJson(req): ApiJson<ExperimentRequest>) -> ApiResult<Response> {
    let (id, pos, stability, derived) = state.jobs.submit(req).await?;
    let body =
        AcceptedDto { id, status: Status::Queued, queue_position: pos, links: LinksDto::new(id), stability, derived };
    let loc = format!("/api/v1/experiments/{id}");
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, loc)], Json(body)).into_response())
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    rig: Option<String>,
    status: Option<String>,
    owner: Option<String>,
    /// Created at or after (RFC 3339 or a date).
    since: Option<String>,
    /// Created before.
    until: Option<String>,
    /// 1..=500, default 50.
    limit: Option<u32>,
    /// From the previous page's `next_cursor`.
    cursor: Option<String>,
}

/// List experiments, newest first.
#[utoipa::path(get, path = "/api/v1/experiments", params(ListQuery),
    responses((status = 200, body = ExperimentPage), (status = 422, body = Problem)))]
async fn list(State(state): State<AppState>, Query(q): Query<ListQuery>) -> ApiResult<Json<ExperimentPage>> {
    let limit = q.limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::invalid("limit", format!("must be an integer in [1, 500], got {limit}")));
    }
    let status = match q.status.as_deref() {
        None => None,
        Some(s) => Some(Status::parse(s).ok_or_else(|| {
            ApiError::invalid(
                "status",
                format!("must be one of queued, running, succeeded, failed, cancelled, aborted; got {s:?}"),
            )
        })?),
    };
    for (name, v) in [("since", &q.since), ("until", &q.until)] {
        if let Some(v) = v {
            if !crate::time::valid_filter(v) {
                return Err(ApiError::invalid(
                    name,
                    format!("must be an RFC 3339 time or a date (YYYY-MM-DD), got {v:?}"),
                ));
            }
        }
    }
    let before_id = match q.cursor.as_deref() {
        None => None,
        Some(c) => Some(
            c.parse::<i64>().map_err(|_| ApiError::invalid("cursor", format!("not a cursor from this API: {c:?}")))?,
        ),
    };
    let f = ListFilter { rig: q.rig, status, owner: q.owner, since: q.since, until: q.until, before_id, limit };
    let rows = state.jobs.store().list(&f).await?;
    let next_cursor = (rows.len() == limit as usize).then(|| rows.last().map(|r| r.id.to_string())).flatten();
    let mut items = Vec::with_capacity(rows.len());
    for r in rows {
        items.push(view_of(&state, r).await?);
    }
    Ok(Json(ExperimentPage { items, next_cursor }))
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct WaitQuery {
    /// Long-poll: wait up to this many seconds (0..=60) for the experiment to end.
    wait: Option<f64>,
}

/// One experiment: status, progress, parameters, verdict, metrics.
#[utoipa::path(get, path = "/api/v1/experiments/{id}", params(("id" = i64, Path), WaitQuery),
    responses((status = 200, body = ExperimentView), (status = 404, body = Problem), (status = 422, body = Problem)))]
async fn get_one(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<WaitQuery>,
) -> ApiResult<Json<ExperimentView>> {
    let id = parse_id(&id)?;
    let row = load(&state, id).await?;
    if let Some(w) = q.wait {
        if !(0.0..=60.0).contains(&w) {
            return Err(ApiError::invalid("wait", format!("must be a number of seconds in [0, 60], got {w}")));
        }
        if !row.status.is_terminal() {
            if let Some(h) = state.jobs.handle(id) {
                let mut rx = h.status.subscribe();
                let _ = tokio::time::timeout(Duration::from_secs_f64(w), rx.wait_for(|s| s.is_terminal())).await;
            }
            return Ok(Json(view_of(&state, load(&state, id).await?).await?));
        }
    }
    Ok(Json(view_of(&state, row).await?))
}

/// Cancel an experiment (a running one is stopped safely).
#[utoipa::path(delete, path = "/api/v1/experiments/{id}", params(("id" = i64, Path)),
    responses((status = 200, body = ExperimentView), (status = 404, body = Problem), (status = 409, body = Problem, description = "Already ended")))]
async fn cancel(State(state): State<AppState>, Path(id): Path<String>) -> ApiResult<Json<ExperimentView>> {
    let id = parse_id(&id)?;
    let row = load(&state, id).await?;
    if row.status.is_terminal() {
        return Err(ApiError::Conflict(format!("experiment {id} has already ended ({})", row.status.as_str())));
    }
    if state.jobs.cancel(id).await? {
        if let Some(h) = state.jobs.handle(id) {
            let mut rx = h.status.subscribe();
            let _ = tokio::time::timeout(Duration::from_secs(5), rx.wait_for(|s| s.is_terminal())).await;
        }
    }
    Ok(Json(view_of(&state, load(&state, id).await?).await?))
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct SamplesQuery {
    /// csv (default) or json.
    format: Option<String>,
}

/// Every 500 Hz sample, streamed, with a metadata header.
#[utoipa::path(get, path = "/api/v1/experiments/{id}/samples", params(("id" = i64, Path), SamplesQuery),
    responses((status = 200, description = "text/csv or application/json"), (status = 404, body = Problem), (status = 422, body = Problem)))]
async fn samples(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<SamplesQuery>,
) -> ApiResult<Response> {
    let id = parse_id(&id)?;
    let row = load(&state, id).await?;
    let meta = crate::export::metadata(&row);
    let pages = state.jobs.store().samples(id);
    match q.format.as_deref().unwrap_or("csv") {
        "csv" => {
            Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], crate::export::csv_body(meta, pages))
                .into_response())
        }
        "json" => {
            Ok(([(header::CONTENT_TYPE, "application/json")], crate::export::json_body(meta, pages)).into_response())
        }
        other => Err(ApiError::invalid("format", format!("must be \"csv\" or \"json\", got {other:?}"))),
    }
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct ModelQuery {
    /// table1 (default) or eq24.
    plant: Option<String>,
    /// kg, in [0, 0.3] (default 0).
    payload_kg: Option<f64>,
}

/// The arm's modes for a payload.
#[utoipa::path(get, path = "/api/v1/model", params(ModelQuery),
    responses((status = 200, body = ModelDto), (status = 422, body = Problem)))]
async fn model(Query(q): Query<ModelQuery>) -> ApiResult<Json<ModelDto>> {
    let plant = PlantPreset::parse(q.plant.as_deref().unwrap_or("table1"))?;
    let payload = Payload::new(q.payload_kg.unwrap_or(0.0));
    payload.validate().map_err(|e| ApiError::invalid("payload_kg", e.reason))?;
    let m = ModalModel::new(plant, &ArmParams::default(), &SensorParams::default(), &payload);
    Ok(Json(ModelDto {
        plant: if plant == PlantPreset::Eq24 { PlantDto::Eq24 } else { PlantDto::Table1 },
        payload_kg: payload.mass_kg,
        modes: modes(&m)
            .into_iter()
            .map(|x| ModeDto { frequency_hz: x.frequency_hz, damping_ratio: x.damping_ratio, residue: x.residue })
            .collect(),
    }))
}

fn analysis_spec(
    controller: ControllerDto,
    gains: GainsDto,
    payload: PayloadDto,
    plant: PlantDto,
) -> ApiResult<ExperimentSpec> {
    let spec = ExperimentSpec {
        controller: controller.into(),
        gains: gains.into(),
        payload: payload.into(),
        plant: plant.into(),
        ..ExperimentSpec::default()
    };
    spec.gains.validate()?;
    spec.payload.validate()?;
    Ok(spec)
}

/// Eq. (23), the alpha interval it allows, and the closed-loop poles over the payload range.
#[utoipa::path(post, path = "/api/v1/analysis/stability", request_body = StabilityRequest,
    responses((status = 200, body = StabilityDto), (status = 400, body = Problem), (status = 422, body = Problem)))]
async fn stability(ApiJson(r): ApiJson<StabilityRequest>) -> ApiResult<Json<StabilityDto>> {
    let spec = analysis_spec(r.controller, r.gains, r.payload, r.plant)?;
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
    let points = r.points.unwrap_or(7);
    if !(2..=31).contains(&points) {
        return Err(ApiError::invalid("points", format!("must be an integer in [2, 31], got {points}")));
    }
    let s = tokio::task::spawn_blocking(move || crate::jobs::stability(&spec, range, points))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok(Json(s))
}

/// Open- and closed-loop frequency responses and the attenuation of each mode (Fig. 6).
#[utoipa::path(post, path = "/api/v1/analysis/frf", request_body = FrfRequest,
    responses((status = 200, body = FrfDto), (status = 400, body = Problem), (status = 422, body = Problem)))]
async fn frf_route(ApiJson(r): ApiJson<FrfRequest>) -> ApiResult<Json<FrfDto>> {
    let spec = analysis_spec(r.controller, r.gains, r.payload, r.plant)?;
    let lo = r.f_min_hz.unwrap_or(0.1);
    let hi = r.f_max_hz.unwrap_or(50.0);
    if !(lo.is_finite() && (0.001..240.0).contains(&lo)) {
        return Err(ApiError::invalid("f_min_hz", format!("must be in [0.001, 240) Hz, got {lo}")));
    }
    if !(hi.is_finite() && hi > lo && hi <= 240.0) {
        return Err(ApiError::invalid("f_max_hz", format!("must be in (f_min_hz, 240] Hz, got {hi}")));
    }
    let points = r.points.unwrap_or(400);
    if !(2..=2000).contains(&points) {
        return Err(ApiError::invalid("points", format!("must be an integer in [2, 2000], got {points}")));
    }
    let out = tokio::task::spawn_blocking(move || {
        let m = spec.model();
        frf::model_frf(&m, spec.controller, &spec.gains, &spec.design, spec.arm.nk(), lo, hi, points as usize)
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok(Json(FrfDto {
        frequency_hz: out.frequency_hz,
        open_loop_db: out.open_loop_db,
        closed_loop_db: out.closed_loop_db,
        attenuation_db: out.attenuation_db,
        tip_dc_gain: out.tip_dc_gain,
    }))
}

fn rig_view(rig: &crate::rig::Rig) -> RigView {
    let snap = rig.snapshot();
    RigView {
        id: rig.id.clone(),
        backend: rig.kind.clone(),
        state: snap.phase.as_str().into(),
        mounted_payload: rig.mounted_payload().into(),
        current_job: *rig.current.lock().expect("current lock"),
        fault: snap.fault.map(FaultDto::from),
        queue_length: rig.queue.lock().expect("queue lock").len() as u64,
        realtime_scheduling: snap.rt.fifo,
        memory_locked: snap.rt.mlock,
        overruns: snap.timing.overruns,
        ticks: snap.tick,
    }
}

/// The rigs and their state.
#[utoipa::path(get, path = "/api/v1/rigs", responses((status = 200, body = [RigView])))]
async fn rigs(State(state): State<AppState>) -> Json<Vec<RigView>> {
    let mut v: Vec<RigView> = state.jobs.rigs().values().map(|r| rig_view(r)).collect();
    v.sort_by(|a, b| a.id.cmp(&b.id));
    Json(v)
}

fn find_rig(state: &AppState, id: &str) -> ApiResult<std::sync::Arc<crate::rig::Rig>> {
    state.jobs.rigs().get(id).cloned().ok_or_else(|| ApiError::NotFound(format!("no rig {id:?}")))
}

/// Emergency stop: 0 V in the next tick; the fault latches until cleared.
#[utoipa::path(post, path = "/api/v1/rigs/{id}/estop", params(("id" = String, Path)),
    responses((status = 202, body = RigActionDto), (status = 404, body = Problem)))]
async fn estop(State(state): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    let rig = find_rig(&state, &id)?;
    rig.send(rt_core::rt::RtCommand::EStop).map_err(|e| ApiError::Unavailable(e.into()))?;
    tracing::warn!(rig = %id, "e-stop requested over HTTP");
    let v = RigActionDto { rig: id, state: rig.snapshot().phase.as_str().into(), detail: "e-stop sent".into() };
    Ok((StatusCode::ACCEPTED, Json(v)).into_response())
}

/// Clear a latched fault (once the safe stop is over).
#[utoipa::path(post, path = "/api/v1/rigs/{id}/clear-fault", params(("id" = String, Path)),
    responses((status = 200, body = RigActionDto), (status = 404, body = Problem), (status = 409, body = Problem)))]
async fn clear_fault(State(state): State<AppState>, Path(id): Path<String>) -> ApiResult<Json<RigActionDto>> {
    let rig = find_rig(&state, &id)?;
    let snap = rig.snapshot();
    if snap.phase != rt_core::rt::Phase::Faulted {
        return Err(ApiError::Conflict(format!("rig {id:?} is {}: nothing to clear", snap.phase.as_str())));
    }
    rig.send(rt_core::rt::RtCommand::ClearFault).map_err(|e| ApiError::Unavailable(e.into()))?;
    let phase = wait_phase(&rig, |p| p != rt_core::rt::Phase::Faulted).await;
    Ok(Json(RigActionDto { rig: id, state: phase.as_str().into(), detail: "fault cleared".into() }))
}

async fn wait_phase(rig: &crate::rig::Rig, ok: impl Fn(rt_core::rt::Phase) -> bool) -> rt_core::rt::Phase {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    loop {
        let p = rig.snapshot().phase;
        if ok(p) || tokio::time::Instant::now() > deadline {
            return p;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Mount a payload (idle rigs only).
#[utoipa::path(put, path = "/api/v1/rigs/{id}/payload", params(("id" = String, Path)), request_body = PayloadDto,
    responses((status = 200, body = RigView), (status = 404, body = Problem), (status = 409, body = Problem), (status = 422, body = Problem)))]
async fn set_payload(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiJson(p): ApiJson<PayloadDto>,
) -> ApiResult<Json<RigView>> {
    let rig = find_rig(&state, &id)?;
    let payload: Payload = p.into();
    payload.validate()?;
    let snap = rig.snapshot();
    if snap.phase != rt_core::rt::Phase::Idle || rig.current.lock().expect("current lock").is_some() {
        return Err(ApiError::Conflict(format!(
            "rig {id:?} is {}: the payload can only change while it is idle",
            snap.phase.as_str()
        )));
    }
    rig.set_payload(payload).map_err(|e| ApiError::Unavailable(e.into()))?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while rig.snapshot().payload != payload && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    Ok(Json(rig_view(&rig)))
}
