//! `GET /api/v1/ws` and `GET /api/v1/foxglove`: the WebSocket routes. The credential is
//! checked here, like every route's (a tool that cannot set a header may give `?token=`);
//! the sessions themselves (subscriptions, frames, the per-viewer filter) are `live/ws.rs`
//! and `live/foxglove`.

use std::sync::Arc;

use axum::extract::ws::WebSocketUpgrade;
use axum::extract::State;
use axum::response::Response;
use axum::Extension;

use super::access::require;
use super::error::ApiError;
use crate::auth::{Principal, Scope};
use crate::live::guard::Credential;
use crate::live::hub::Live;

/// Live samples and events over WebSocket (upgrade with `GET`; messages in TELEMETRY.md).
///
/// After the upgrade the client sends `{"op": "subscribe", "rig", "rate_hz": 500 | 100 | 50 | 10,
/// "format": "json" | "binary", "events": true}`; the gateway answers `subscribed`, then
/// telemetry frames, events, `lag` notices and `error` messages.
#[utoipa::path(get, path = "/api/v1/ws", tag = "live", params(TokenQuery),
    responses((status = 101, description = "Switching Protocols: the WebSocket session starts"),
        (status = 400, body = crate::dto::Problem, content_type = "application/problem+json",
            description = "Not a WebSocket upgrade request"),
        (status = 426, body = crate::dto::Problem, content_type = "application/problem+json",
            description = "The connection cannot be upgraded")))]
pub async fn handler(
    ws: WebSocketUpgrade,
    State(live): State<Arc<Live>>,
    Extension(p): Extension<Principal>,
    credential: Option<Extension<Credential>>,
) -> Result<Response, ApiError> {
    require(&p, Scope::ExperimentsRead)?;
    let guard = live.guards.enter(credential.map(|Extension(c)| c));
    Ok(crate::live::ws::upgrade(ws, live, p, guard))
}

/// The credential of a WebSocket upgrade, for tools that cannot set the `Authorization`
/// header (a browser's WebSocket, Foxglove); `http::authn` reads it. The header or the
/// session cookie is preferred: a URL may be logged by a proxy in between.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct TokenQuery {
    /// An API token (`rgw_...`), instead of `Authorization: Bearer`.
    #[allow(dead_code)]
    token: Option<String>,
}

/// The rigs' live samples and events in the Foxglove WebSocket protocol (upgrade with `GET`,
/// subprotocol `foxglove.sdk.v1` or `foxglove.websocket.v1`; channels in TELEMETRY.md).
///
/// The gateway sends `serverInfo` and `advertise` (three JSON channels per rig: samples,
/// events, status, each with its JSON Schema); the client sends `subscribe` and
/// `unsubscribe`; samples arrive one Message Data frame each, stamped with the tick's time.
#[utoipa::path(get, path = "/api/v1/foxglove", tag = "live", params(TokenQuery),
    responses((status = 101, description = "Switching Protocols: the Foxglove session starts"),
        (status = 400, body = crate::dto::Problem, content_type = "application/problem+json",
            description = "Not a WebSocket upgrade request, or no Foxglove subprotocol offered"),
        (status = 426, body = crate::dto::Problem, content_type = "application/problem+json",
            description = "The connection cannot be upgraded")))]
pub async fn foxglove(
    ws: WebSocketUpgrade,
    State(live): State<Arc<Live>>,
    State(state): State<crate::state::AppState>,
    Extension(p): Extension<Principal>,
    credential: Option<Extension<Credential>>,
) -> Result<Response, ApiError> {
    require(&p, Scope::ExperimentsRead)?;
    let ws = crate::live::foxglove::choose(ws).ok_or_else(|| {
        ApiError::BadRequest(format!(
            "Sec-WebSocket-Protocol: this endpoint speaks the Foxglove WebSocket protocol; offer {}",
            crate::live::foxglove::protocol::SUBPROTOCOLS.join(" or ")
        ))
    })?;
    let guard = live.guards.enter(credential.map(|Extension(c)| c));
    let video = crate::live::foxglove::Video {
        cameras: state.jobs.rigs().iter().filter_map(|(id, r)| Some((id.clone(), r.camera()?.clone()))).collect(),
        gate: super::camera::foxglove_gate(&state, &p),
    };
    Ok(crate::live::foxglove::upgrade(ws, live, p, guard, video))
}
