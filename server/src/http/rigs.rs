//! `/api/v1/rigs`: the rigs and their state, e-stop, clearing a fault, mounting a payload.

use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use rt_core::params::Payload;
use rt_core::rt::Phase;
use utoipa::IntoParams;

use super::access::{from, lease_epoch, require};
use super::error::{ApiError, ApiResult, Problem};
use super::extract::ApiJson;
use crate::auth::{Principal, Scope};
use crate::booking::Kind;
use crate::dto::{CameraDto, FaultDto, LeaseDto, LinkDto, PayloadDto, QueueEntryDto, RigActionDto, RigView};
use crate::jobs::lease::Stamp;
use crate::rig::Rig;
use crate::state::AppState;
use crate::time::rfc3339;

/// Path parameter: a rig id. For the OpenAPI document only.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)]
pub struct RigPath {
    /// A rig id from `GET /api/v1/rigs`.
    id: String,
}

pub(crate) fn rig_view(state: &AppState, rig: &Rig, p: &Principal) -> RigView {
    let snap = rig.snapshot();
    let l = state.jobs.leases().get(rig.id());
    let staff = p.role.staff();
    // Whether the caller may be told which run this is: staff, or the run's owner.
    let sees = |id: crate::domain::ExperimentId| staff || state.jobs.handle(id).is_some_and(|h| h.owner == p.name);
    let lease = LeaseDto {
        epoch: l.epoch,
        state: match &l.holder {
            None => "walk-up",
            Some(b) if b.kind == Kind::Maintenance => "maintenance",
            Some(_) => "booked",
        }
        .into(),
        yours: l.holder.as_ref().is_none_or(|b| b.kind == Kind::Slot && b.holder == p.name),
        booking: l.holder.as_ref().map(|b| b.id),
        holder: l.holder.as_ref().filter(|b| staff || b.holder == p.name).map(|b| b.holder.clone()),
        ends_at: l.holder.as_ref().map(|b| rfc3339(b.end_ms)),
        next_booking_at: l.next.as_ref().map(|b| rfc3339(b.start_ms)),
    };
    let queue = rig
        .queued()
        .into_iter()
        .enumerate()
        .filter_map(|(pos, id)| {
            let h = state.jobs.handle(id)?;
            let yours = h.owner == p.name;
            Some(QueueEntryDto {
                position: pos as u64,
                experiment: (yours || staff).then_some(id),
                yours,
                eta_s: state.jobs.eta(id),
                lease: if h.stamp == Some(Stamp::WalkUp) { "walk-up" } else { "slot" }.into(),
            })
        })
        .collect();
    let offline = snap.offline && matches!(snap.phase, Phase::Idle | Phase::Faulted) && snap.fault.is_none();
    RigView {
        id: rig.id().to_string(),
        backend: if rig.kind().is_hardware() { "hardware" } else { "sim" }.into(),
        state: if offline { "offline" } else { snap.phase.as_str() }.into(),
        mounted_payload: rig.mounted_payload().into(),
        // Another student's run is named to its audience only (as on the live streams).
        current_job: rig.current().filter(|id| sees(*id)),
        fault: snap.fault.map(FaultDto::from).map(|mut f| {
            f.experiment = f.experiment.filter(|id| sees(crate::domain::ExperimentId(*id as i64)));
            f
        }),
        queue_length: rig.queue_len() as u64,
        realtime_scheduling: snap.rt.fifo,
        memory_locked: snap.rt.mlock,
        loop_pinned: snap.rt.pinned,
        overruns: snap.timing.overruns,
        ticks: snap.tick,
        lease,
        queue,
        link: rig.link().map(|(s, node)| LinkDto::new(rig.kind().as_str(), node, &s)),
        gateway: state.fleet.name.clone(),
        online: true,
        camera: rig.camera().map(|c| {
            let st = c.status();
            CameraDto {
                source: c.config.source.kind().into(),
                state: st.health.as_str().into(),
                since: rfc3339(st.since_ms),
                detail: (!st.detail.is_empty()).then_some(st.detail),
                width: st.width,
                height: st.height,
                fps: c.config.fps,
            }
        }),
    }
}

/// Another gateway's rig, as the fleet knows it.
fn remote_view(r: crate::fleet::RemoteRig) -> RigView {
    RigView {
        id: r.rig.id,
        backend: r.rig.backend,
        state: if r.online { r.rig.state } else { "offline".into() },
        mounted_payload: crate::dto::PayloadDto { mass_kg: r.rig.mounted_payload_kg, inertia_kgm2: 0.0 },
        current_job: None,
        fault: None,
        queue_length: 0,
        realtime_scheduling: false,
        memory_locked: false,
        loop_pinned: false,
        overruns: 0,
        ticks: 0,
        lease: crate::dto::LeaseDto {
            epoch: 0,
            state: "remote".into(),
            yours: false,
            booking: None,
            holder: None,
            ends_at: None,
            next_booking_at: None,
        },
        queue: Vec::new(),
        link: None,
        gateway: r.rig.gateway,
        online: r.online,
        camera: None,
    }
}

/// The rigs and their state.
#[utoipa::path(get, path = "/api/v1/rigs", tag = "rigs", responses((status = 200, body = [RigView])))]
pub async fn rigs(State(state): State<AppState>, Extension(p): Extension<Principal>) -> Json<Vec<RigView>> {
    let mut v: Vec<RigView> = state.jobs.rigs().values().map(|r| rig_view(&state, r, &p)).collect();
    if state.fleet.enabled {
        v.extend(state.fleet.remote_rigs().into_iter().map(remote_view));
    }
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
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "More than 10 e-stops from this user in a minute (the first latched the fault)",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Command queue full")))]
pub async fn estop(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    // Open to every caller who can see the rig: stopping the arm must never wait for a role.
    let rig = find_rig(&state, &id)?;
    if let Err(wait) = state.estops.hit(&p.name) {
        return Err(ApiError::TooMany {
            detail: format!(
                "{:?} sent {} e-stops in the last minute; the rig is {} (the first latched the fault)",
                p.name,
                crate::state::ESTOPS_PER_MINUTE,
                rig.snapshot().phase.as_str()
            ),
            retry_after_s: wait,
        });
    }
    rig.estop()?;
    state.accounts.audit(&p.name, "rig.estop", Some(&id), from(&p).as_deref(), None).await;
    tracing::warn!(rig = %id, "e-stop requested over HTTP");
    let v = RigActionDto { rig: id, state: rig.snapshot().phase.as_str().into(), detail: "e-stop sent".into() };
    Ok((StatusCode::ACCEPTED, Json(v)).into_response())
}

/// Clear a latched fault (once the safe stop is over).
#[utoipa::path(post, path = "/api/v1/rigs/{id}/clear-fault", tag = "rigs", params(RigPath, ("Lease-Epoch" = Option<u64>, Header, description = "The lease epoch from GET /api/v1/rigs this command belongs to; a stale one is refused (409)")),
    responses((status = 200, body = RigActionDto),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "The rig is booked by someone else (the detail names the slot)"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "No fault to clear, or a stale Lease-Epoch"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad Lease-Epoch"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Command queue full")))]
pub async fn clear_fault(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Json<RigActionDto>> {
    require(&p, Scope::RigsControl)?;
    let rig = find_rig(&state, &id)?;
    state.jobs.may_control(&id, &p, lease_epoch(&headers)?)?;
    rig.clear_fault()?;
    state.accounts.audit(&p.name, "rig.clear-fault", Some(&id), from(&p).as_deref(), None).await;
    let phase = wait_phase(&rig, |p| p != Phase::Faulted).await;
    Ok(Json(RigActionDto { rig: id, state: phase.as_str().into(), detail: "fault cleared".into() }))
}

/// Mount a payload (idle rigs only).
#[utoipa::path(put, path = "/api/v1/rigs/{id}/payload", tag = "rigs", params(RigPath, ("Lease-Epoch" = Option<u64>, Header, description = "The lease epoch from GET /api/v1/rigs this command belongs to; a stale one is refused (409)")), request_body = PayloadDto,
    responses((status = 200, body = RigView),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "The rig is booked by someone else (the detail names the slot)"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such rig"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The rig is not idle, or a stale Lease-Epoch"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Command queue full")))]
pub async fn set_payload(
    State(state): State<AppState>,
    Extension(who): Extension<Principal>,
    headers: HeaderMap,
    Path(id): Path<String>,
    ApiJson(p): ApiJson<PayloadDto>,
) -> ApiResult<Json<RigView>> {
    require(&who, Scope::RigsControl)?;
    let rig = find_rig(&state, &id)?;
    state.jobs.may_control(&id, &who, lease_epoch(&headers)?)?;
    let payload: Payload = p.into();
    payload.validate()?;
    rig.set_payload(payload)?;
    let what = format!("{} kg, {} kg m^2", payload.mass_kg, payload.inertia_kgm2);
    state.accounts.audit(&who.name, "rig.payload", Some(&id), from(&who).as_deref(), Some(&what)).await;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while rig.snapshot().payload != payload && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    Ok(Json(rig_view(&state, &rig, &who)))
}
