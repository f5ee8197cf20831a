//! `GET /api/v1/ws`: the WebSocket route. The credential is checked here, like every route's;
//! the session itself (subscriptions, frames, the per-viewer filter) is `live/ws.rs`.

use std::sync::Arc;

use axum::extract::ws::WebSocketUpgrade;
use axum::extract::State;
use axum::response::Response;
use axum::Extension;

use super::access::require;
use super::error::ApiError;
use crate::auth::{Principal, Scope};
use crate::live::hub::{Live, Viewer};

/// Live samples and events over WebSocket (upgrade with `GET`; messages in TELEMETRY.md).
///
/// After the upgrade the client sends `{"op": "subscribe", "rig", "rate_hz": 500 | 100 | 50 | 10,
/// "format": "json" | "binary", "events": true}`; the gateway answers `subscribed`, then
/// telemetry frames, events, `lag` notices and `error` messages.
#[utoipa::path(get, path = "/api/v1/ws", tag = "live",
    responses((status = 101, description = "Switching Protocols: the WebSocket session starts"),
        (status = 400, body = crate::dto::Problem, content_type = "application/problem+json",
            description = "Not a WebSocket upgrade request"),
        (status = 426, body = crate::dto::Problem, content_type = "application/problem+json",
            description = "The connection cannot be upgraded")))]
pub async fn handler(
    ws: WebSocketUpgrade,
    State(live): State<Arc<Live>>,
    Extension(p): Extension<Principal>,
) -> Result<Response, ApiError> {
    require(&p, Scope::ExperimentsRead)?;
    let viewer = Viewer { name: p.name.clone(), staff: p.role.staff() };
    Ok(crate::live::ws::upgrade(ws, live, viewer))
}
