//! `/api/v1/rigs`: the rigs and their state, e-stop, clearing a fault, mounting a payload.

use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use rt_core::params::Payload;
use rt_core::rt::Phase;
use utoipa::IntoParams;

use super::access::{from, require};
use super::error::{ApiError, ApiResult, Problem};
use super::extract::ApiJson;
use crate::auth::{Principal, Scope};
use crate::dto::{FaultDto, PayloadDto, RigActionDto, RigView};
use crate::rig::Rig;
use crate::state::AppState;

/// Path parameter: a rig id. For the OpenAPI document only.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)]
pub struct RigPath {
    /// A rig id from `GET /api/v1/rigs`.
    id: String,
}

pub(crate) fn rig_view(rig: &Rig) -> RigView {
    let snap = rig.snapshot();
    RigView {
        id: rig.id().to_string(),
        backend: rig.kind().as_str().into(),
        state: snap.phase.as_str().into(),
        mounted_payload: rig.mounted_payload().into(),
        current_job: rig.current(),
        fault: snap.fault.map(FaultDto::from),
        queue_length: rig.queue_len() as u64,
        realtime_scheduling: snap.rt.fifo,
        memory_locked: snap.rt.mlock,
        overruns: snap.timing.overruns,
        ticks: snap.tick,
    }
}

/// The rigs and their state.
#[utoipa::path(get, path = "/api/v1/rigs", tag = "rigs", responses((status = 200, body = [RigView])))]
pub async fn rigs(State(state): State<AppState>) -> Json<Vec<RigView>> {
    let mut v: Vec<RigView> = state.jobs.rigs().values().map(|r| rig_view(r)).collect();
    v.sort_by(|a, b| a.id.cmp(&b.id));
    Json(v)
}

fn find_rig(state: &AppState, id: &str) -> ApiResult<std::sync::Arc<Rig>> {
    state.jobs.rigs().get(id).cloned().ok_or_else(|| ApiError::NotFound(format!("no rig {id:?}")))
}

/// Polls the rig's state (bounded) until `ok`.
async fn wait_phase(rig: &Rig, ok: impl Fn(Phase) -> bool) -> Phase {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    loop {
        let p = rig.snapshot().phase;
        if ok(p) || tokio::time::Instant::now() > deadline {
            return p;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Emergency stop: 0 V in the next tick; the fault latches until cleared.
#[utoipa::path(post, path = "/api/v1/rigs/{id}/estop", tag = "rigs", params(RigPath),
    responses((status = 202, body = RigActionDto, description = "Sent to the loop"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Command queue full")))]
pub async fn estop(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    // Open to every caller who can see the rig: stopping the arm must never wait for a role.
    let rig = find_rig(&state, &id)?;
    rig.estop()?;
    state.accounts.audit(&p.name, "rig.estop", Some(&id), from(&p, &headers).as_deref(), None).await;
    tracing::warn!(rig = %id, "e-stop requested over HTTP");
    let v = RigActionDto { rig: id, state: rig.snapshot().phase.as_str().into(), detail: "e-stop sent".into() };
    Ok((StatusCode::ACCEPTED, Json(v)).into_response())
}

/// Clear a latched fault (once the safe stop is over).
#[utoipa::path(post, path = "/api/v1/rigs/{id}/clear-fault", tag = "rigs", params(RigPath),
    responses((status = 200, body = RigActionDto),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig"),
        (status = 409, body = Problem, content_type = "application/problem+json", description = "No fault to clear"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Command queue full")))]
pub async fn clear_fault(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Json<RigActionDto>> {
    require(&p, Scope::RigsControl)?;
    let rig = find_rig(&state, &id)?;
    rig.clear_fault()?;
    state.accounts.audit(&p.name, "rig.clear-fault", Some(&id), from(&p, &headers).as_deref(), None).await;
    let phase = wait_phase(&rig, |p| p != Phase::Faulted).await;
    Ok(Json(RigActionDto { rig: id, state: phase.as_str().into(), detail: "fault cleared".into() }))
}

/// Mount a payload (idle rigs only).
#[utoipa::path(put, path = "/api/v1/rigs/{id}/payload", tag = "rigs", params(RigPath), request_body = PayloadDto,
    responses((status = 200, body = RigView),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig"),
        (status = 409, body = Problem, content_type = "application/problem+json", description = "The rig is not idle"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Command queue full")))]
pub async fn set_payload(
    State(state): State<AppState>,
    Extension(caller): Extension<Principal>,
    headers: HeaderMap,
    Path(id): Path<String>,
    ApiJson(p): ApiJson<PayloadDto>,
) -> ApiResult<Json<RigView>> {
    require(&caller, Scope::RigsControl)?;
    let rig = find_rig(&state, &id)?;
    let payload: Payload = p.into();
    payload.validate()?;
    rig.set_payload(payload)?;
    let what = format!("{} kg, {} kg m^2", payload.mass_kg, payload.inertia_kgm2);
    state.accounts.audit(&caller.name, "rig.payload", Some(&id), from(&caller, &headers).as_deref(), Some(&what)).await;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while rig.snapshot().payload != payload && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    Ok(Json(rig_view(&rig)))
}
