//! `GET /api/v1/health`: liveness and readiness for containers, load balancers and people.
//!
//! Anyone gets the verdict and the names of the failing checks; the details (version, free
//! bytes, Zenoh peers, each rig) need a staff credential with `ops:read`. The database is
//! probed at most once every 2 s, however often health is asked.
//!
//! Ready means: the database takes a write (one row rewritten through the writer), the data
//! directory has free space above the watermark and no storage fault is set, every rig's
//! loop is ticking, and Zenoh is as configured. A Zenoh client still waiting for its
//! router is reported but does not make the gateway unready: the rigs and the HTTP API work
//! without it (choice documented in ARCHITECTURE.md).

use std::time::Duration;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;

use crate::config::ZenohMode;
use crate::dto::{HealthCheckDto, HealthDto, RigHealthDto, StorageHealthDto, ZenohHealthDto};
use crate::state::AppState;

/// How long the database write may take before it counts as failed.
const DB_TIMEOUT: Duration = Duration::from_secs(2);

/// Liveness and readiness.
#[utoipa::path(get, path = "/api/v1/health", tag = "service",
    responses((status = 200, body = HealthDto, description = "Ready"),
        (status = 503, body = HealthDto, description = "Alive but not ready: the checks say why")))]
pub async fn health(State(state): State<AppState>, headers: axum::http::HeaderMap) -> Response {
    let database = probe(&state).await;
    let storage = storage(&state);
    let mut rigs: Vec<RigHealthDto> = state
        .jobs
        .rigs()
        .values()
        .map(|r| {
            let ticking = r.loop_ticking();
            let snap = r.snapshot();
            RigHealthDto {
                id: r.id().to_string(),
                ok: ticking,
                state: snap.phase.as_str().into(),
                ticks: snap.tick,
                detail: (!ticking).then(|| "the loop has not ticked for over a second".to_string()),
            }
        })
        .collect();
    rigs.sort_by(|a, b| a.id.cmp(&b.id));
    let links = state.zenoh_links().await;
    let zenoh = match &state.config.zenoh {
        ZenohMode::Off => ZenohHealthDto { mode: "off".into(), session: false, ok: true, routers: 0, peers: 0 },
        m => {
            let (routers, peers) = links.unwrap_or((0, 0));
            let listen = matches!(m, ZenohMode::Listen(_));
            ZenohHealthDto {
                mode: if listen { "peer" } else { "client" }.into(),
                session: links.is_some(),
                ok: links.is_some() || !listen,
                routers: routers as u64,
                peers: peers as u64,
            }
        }
    };
    let failing: Vec<String> = [
        ("database", database.ok),
        ("storage", storage.ok),
        ("rigs", rigs.iter().all(|r| r.ok)),
        ("zenoh", zenoh.ok),
        ("closing", !state.closing()),
    ]
    .into_iter()
    .filter(|(_, ok)| !ok)
    .map(|(n, _)| n.to_string())
    .collect();
    let ready = failing.is_empty();
    let staff = match super::authn::principal_of(&state, &headers).await {
        Some(p) => p.role.staff() && p.may(crate::auth::Scope::OpsRead),
        None => false,
    };
    let body = HealthDto {
        status: if ready { "ready" } else { "unavailable" }.into(),
        live: true,
        ready,
        failing,
        version: staff.then(|| env!("CARGO_PKG_VERSION").into()),
        database: staff.then_some(database),
        storage: staff.then_some(storage),
        rigs: staff.then_some(rigs),
        zenoh: staff.then_some(zenoh),
    };
    let code = if ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (code, Json(body)).into_response()
}

/// How long a probe's verdict stands: health is polled by load balancers and anonymous
/// callers; the database takes at most one probe write per this, whatever the rate.
const PROBE_FOR: Duration = Duration::from_secs(2);

/// The database check: one write through the writer, its verdict shared for [`PROBE_FOR`].
async fn probe(state: &AppState) -> HealthCheckDto {
    let mut last = state.health_probe.lock().await;
    if let Some((at, v)) = last.as_ref() {
        if at.elapsed() < PROBE_FOR {
            return v.clone();
        }
    }
    let v = match tokio::time::timeout(DB_TIMEOUT, state.jobs.store().probe()).await {
        Ok(Ok(())) => HealthCheckDto { ok: true, detail: None },
        Ok(Err(e)) => HealthCheckDto { ok: false, detail: Some(format!("the database refuses writes: {e}")) },
        Err(_) => HealthCheckDto { ok: false, detail: Some("the database did not take a write within 2 s".into()) },
    };
    *last = Some((std::time::Instant::now(), v.clone()));
    v
}

fn storage(state: &AppState) -> StorageHealthDto {
    let store = state.jobs.store();
    let space = store.space();
    let free = space.free();
    let fault = store.fault();
    let mb = |b: u64| b as f64 / 1e6;
    let detail = match (&fault, &free) {
        (Some((f, d)), _) => Some(format!("{} ({d}); new experiments are refused until a write commits", f.cause())),
        (None, Err(e)) => Some(format!("the free space of the data directory is unknown: {e}")),
        (None, Ok(f)) if *f < space.watermark() => Some(format!(
            "{:.1} MB free, below the {:.1} MB watermark (storage.min_free_mb): new experiments are refused",
            mb(*f),
            mb(space.watermark())
        )),
        _ => None,
    };
    StorageHealthDto {
        ok: detail.is_none(),
        free_bytes: free.unwrap_or(0),
        min_free_bytes: space.watermark(),
        promised_bytes: space.promised(),
        reserve: space.reserve_present(),
        fault: fault.map(|(f, _)| f.as_str().to_string()),
        detail,
    }
}
