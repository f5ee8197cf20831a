//! `GET /api/v1/health`: liveness and readiness for containers, load balancers and people.
//!
//! Ready means: the database takes a write (one row rewritten through the writer), every
//! rig's loop is ticking, and Zenoh is as configured. A Zenoh client still waiting for its
//! router is reported but does not make the gateway unready: the rigs and the HTTP API work
//! without it (choice documented in ARCHITECTURE.md).

use std::time::Duration;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;

use crate::config::ZenohMode;
use crate::dto::{HealthCheckDto, HealthDto, RigHealthDto, ZenohHealthDto};
use crate::state::AppState;

/// How long the database write may take before it counts as failed.
const DB_TIMEOUT: Duration = Duration::from_secs(2);

/// Liveness and readiness.
#[utoipa::path(get, path = "/api/v1/health", tag = "service",
    responses((status = 200, body = HealthDto, description = "Ready"),
        (status = 503, body = HealthDto, description = "Alive but not ready: the checks say why")))]
pub async fn health(State(state): State<AppState>) -> Response {
    let database = match tokio::time::timeout(DB_TIMEOUT, state.jobs.store().probe()).await {
        Ok(Ok(())) => HealthCheckDto { ok: true, detail: None },
        Ok(Err(e)) => HealthCheckDto { ok: false, detail: Some(format!("the database refuses writes: {e}")) },
        Err(_) => HealthCheckDto { ok: false, detail: Some("the database did not take a write within 2 s".into()) },
    };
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
    let ready = database.ok && rigs.iter().all(|r| r.ok) && zenoh.ok && !state.closing();
    let body = HealthDto {
        status: if ready { "ready" } else { "unavailable" }.into(),
        live: true,
        ready,
        version: env!("CARGO_PKG_VERSION").into(),
        database,
        rigs,
        zenoh,
    };
    let code = if ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (code, Json(body)).into_response()
}
