//! WebSocket `/api/v1/ws`: live samples of a rig and experiment events.
//!
//! Client messages (JSON text):
//!
//! ```text
//!     {"op": "subscribe", "rig": "sim", "rate_hz": 500 | 100 | 50 | 10,
//!      "format": "json" | "binary", "events": true}
//!     {"op": "unsubscribe"}
//! ```
//!
//! Server messages: `{"type": "subscribed", ...}`, telemetry frames (see [`super::wire`]; as
//! binary messages with `"format": "binary"`), event frames `{"type": "event", ...}`,
//! `{"type": "lag", "dropped_frames": n}` when this client fell behind and lost the oldest
//! frames, `{"type": "hidden", ...}` when the rig starts running an experiment this viewer
//! may not see (its samples and events are withheld until it ends: the same rule as HTTP),
//! and `{"type": "error", "detail": ...}` for a bad request. The server pings every
//! 15 s and closes a connection that has said nothing for 60 s, or that sends a message over
//! 64 KiB.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use serde::Deserialize;
use serde_json::json;
use tokio::sync::broadcast::{self, error::RecvError};

use super::guard::Guard;
use super::hub::{Event, Frame, Live, Viewer, RATES};

#[derive(Debug, Deserialize)]
#[serde(tag = "op", rename_all = "lowercase", deny_unknown_fields)]
enum ClientMsg {
    Subscribe {
        rig: String,
        #[serde(default)]
        rate_hz: Option<u32>,
        #[serde(default)]
        format: Option<String>,
        #[serde(default)]
        events: Option<bool>,
    },
    Unsubscribe,
}

/// Bytes tungstenite zero-fills before every read attempt. Its default (128 KiB) is memset
/// each time the session polls the socket, once per frame sent: at 1 000 viewers that was
/// half the gateway's CPU. Clients send only small control messages; larger ones still
/// arrive, in several reads.
const READ_BUFFER: usize = 4096;
/// Largest message a client may send (subscriptions are ~100 bytes; tungstenite's default,
/// 64 MiB, would let one client make the gateway buffer that much).
const MAX_CLIENT_MESSAGE: usize = 64 * 1024;

/// The read buffer and message limits of every live WebSocket (this one and `live::foxglove`).
pub fn limited(ws: WebSocketUpgrade) -> WebSocketUpgrade {
    ws.read_buffer_size(READ_BUFFER).max_message_size(MAX_CLIENT_MESSAGE).max_frame_size(MAX_CLIENT_MESSAGE)
}

/// Starts the session of `viewer` once the upgrade completes (the route is `http/ws.rs`).
pub fn upgrade(ws: WebSocketUpgrade, live: Arc<Live>, viewer: Viewer, guard: Guard) -> Response {
    limited(ws).on_upgrade(move |socket| session(socket, live, viewer, guard))
}

struct Sub {
    frames: Option<broadcast::Receiver<Arc<Frame>>>,
    binary: bool,
    rig: String,
    events: Option<broadcast::Receiver<Arc<Event>>>,
}

async fn recv_frame(s: &mut Option<broadcast::Receiver<Arc<Frame>>>) -> Result<Arc<Frame>, RecvError> {
    match s {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

async fn recv_event(s: &mut Option<broadcast::Receiver<Arc<Event>>>) -> Result<Arc<Event>, RecvError> {
    match s {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

async fn session(mut socket: WebSocket, live: Arc<Live>, viewer: Viewer, guard: Guard) {
    let counters = live.counters.clone();
    counters.ws_clients.fetch_add(1, Ordering::Relaxed);
    let mut sub = Sub { frames: None, binary: false, rig: String::new(), events: None };
    let mut ping = tokio::time::interval(Duration::from_secs(15));
    ping.tick().await;
    let mut last_heard = tokio::time::Instant::now();
    let mut closing = live.closing.subscribe();
    // Withholding an experiment's samples from this viewer (told once per experiment).
    let mut hidden = false;
    let mut guard = guard;
    loop {
        tokio::select! {
            res = closing.changed() => {
                let shutting = res.is_err() || *closing.borrow_and_update();
                if !shutting {
                    continue;
                }
                let frame = axum::extract::ws::CloseFrame { code: 1001, reason: "the gateway is shutting down".into() };
                let _ = socket.send(Message::Close(Some(frame))).await;
                break;
            }
            Ok(()) = guard.revoked.changed() => {
                let Some(why) = guard.revoked.borrow_and_update().clone() else { continue };
                let frame = axum::extract::ws::CloseFrame { code: 1008, reason: close_reason(&why).into() };
                let _ = socket.send(Message::Close(Some(frame))).await;
                break;
            }
            msg = socket.recv() => {
                let Some(Ok(msg)) = msg else { break };
                last_heard = tokio::time::Instant::now();
                match msg {
                    Message::Text(t) => {
                        let reply = handle(&live, &mut sub, t.as_str());
                        if socket.send(Message::Text(reply.to_string().into())).await.is_err() {
                            break;
                        }
                    }
                    Message::Close(_) => break,
                    _ => {}
                }
            }
            f = recv_frame(&mut sub.frames) => {
                if let Ok(f) = &f {
                    let sees = super::hub::sees(&viewer, f.audience.as_deref());
                    if !sees && hidden {
                        continue;
                    }
                    if !sees {
                        hidden = true;
                        let m = json!({"type": "hidden", "v": 1, "rig": sub.rig,
                            "detail": "the rig is running another user's experiment: its samples are private until it ends"});
                        if socket.send(Message::Text(m.to_string().into())).await.is_err() {
                            break;
                        }
                        continue;
                    }
                    hidden = false;
                }
                let msg = match f {
                    Ok(f) if sub.binary => Message::Binary(f.binary.clone()),
                    Ok(f) => Message::Text(f.json.clone()),
                    Err(RecvError::Lagged(n)) => {
                        counters.ws_frames_dropped.fetch_add(n, Ordering::Relaxed);
                        Message::Text(json!({"type": "lag", "v": 1, "dropped_frames": n}).to_string().into())
                    }
                    Err(RecvError::Closed) => break,
                };
                // A client that takes nothing for 30 s is gone: close it.
                match tokio::time::timeout(Duration::from_secs(30), socket.send(msg)).await {
                    Ok(Ok(())) => {}
                    _ => break,
                }
                counters.ws_frames_sent.fetch_add(1, Ordering::Relaxed);
            }
            e = recv_event(&mut sub.events) => {
                match e {
                    Ok(e) if sub.rig.is_empty() || e.rig == sub.rig => {
                        if let Some(json) = e.json_for(&viewer) {
                            if socket.send(Message::Text(json.clone())).await.is_err() {
                                break;
                            }
                        }
                    }
                    Ok(_) => {}
                    Err(RecvError::Lagged(n)) => {
                        let m = json!({"type": "lag", "v": 1, "dropped_events": n}).to_string();
                        if socket.send(Message::Text(m.into())).await.is_err() {
                            break;
                        }
                    }
                    Err(RecvError::Closed) => break,
                }
            }
            _ = ping.tick() => {
                if last_heard.elapsed() > Duration::from_secs(60) {
                    let _ = socket.send(Message::Close(None)).await;
                    break;
                }
                if socket.send(Message::Ping(axum::body::Bytes::from_static(b"rg"))).await.is_err() {
                    break;
                }
            }
        }
    }
    // Finish the closing handshake (tungstenite queues the reply to a client's close frame
    // until the next write), bounded for a client that takes nothing.
    let _ = tokio::time::timeout(Duration::from_secs(1), futures::SinkExt::close(&mut socket)).await;
    counters.ws_clients.fetch_sub(1, Ordering::Relaxed);
}

/// A close frame's reason from why a credential stopped holding (at most 123 bytes).
pub fn close_reason(why: &str) -> String {
    let mut r = format!("credential no longer valid: {why}");
    while r.len() > 123 {
        r.pop();
    }
    r
}

fn handle(hub: &Live, sub: &mut Sub, text: &str) -> serde_json::Value {
    let msg: ClientMsg = match serde_json::from_str(text) {
        Ok(m) => m,
        Err(e) => return json!({"type": "error", "v": 1, "detail": format!("bad message: {e}")}),
    };
    match msg {
        ClientMsg::Unsubscribe => {
            sub.frames = None;
            sub.events = None;
            json!({"type": "unsubscribed", "v": 1})
        }
        ClientMsg::Subscribe { rig, rate_hz, format, events } => {
            let Some(live) = hub.rigs.get(&rig) else {
                let mut ids: Vec<&String> = hub.rigs.keys().collect();
                ids.sort();
                return json!({"type": "error", "v": 1, "field": "rig", "detail": format!("rig: must be one of {ids:?}, got {rig:?}")});
            };
            let rate = rate_hz.unwrap_or(500);
            let rx = if rate == 500 {
                live.full.subscribe()
            } else if let Some(tx) = live.decimated.get(&rate) {
                tx.subscribe()
            } else {
                return json!({"type": "error", "v": 1, "field": "rate_hz", "detail": format!("rate_hz: must be one of 500, {RATES:?}, got {rate}")});
            };
            let binary = match format.as_deref().unwrap_or("json") {
                "json" => false,
                "binary" => true,
                other => {
                    return json!({"type": "error", "v": 1, "field": "format", "detail": format!("format: must be \"json\" or \"binary\", got {other:?}")})
                }
            };
            sub.frames = Some(rx);
            sub.binary = binary;
            sub.rig = rig.clone();
            sub.events = events.unwrap_or(true).then(|| hub.events.subscribe());
            json!({"type": "subscribed", "v": 1, "rig": rig, "rate_hz": rate, "format": if binary { "binary" } else { "json" }})
        }
    }
}
