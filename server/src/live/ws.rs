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

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use futures::stream::SplitStream;
use futures::{SinkExt, StreamExt};
use serde::Deserialize;
use serde_json::json;
use tokio::sync::broadcast::{
    self,
    error::{RecvError, TryRecvError},
};
use tokio::sync::mpsc;

use super::guard::Guard;
use super::hub::{Counters, Event, Frame, Live, Viewer, RATES};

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
    /// Withholding an experiment's samples from this viewer (told once per experiment).
    hidden: bool,
}

/// What a frame (or a lag) becomes for this viewer.
enum Out {
    Send(Message),
    /// Withheld (the viewer was told once).
    Skip,
    /// The stream ended.
    End,
}

impl Sub {
    fn message(&mut self, viewer: &Viewer, f: Result<Arc<Frame>, RecvError>, counters: &Counters) -> Out {
        match f {
            Ok(f) => {
                if !super::hub::sees(viewer, f.audience.as_deref()) {
                    if self.hidden {
                        return Out::Skip;
                    }
                    self.hidden = true;
                    let m = json!({"type": "hidden", "v": 1, "rig": self.rig,
                        "detail": "the rig is running another user's experiment: its samples are private until it ends"});
                    return Out::Send(Message::Text(m.to_string().into()));
                }
                self.hidden = false;
                Out::Send(if self.binary { Message::Binary(f.binary.clone()) } else { Message::Text(f.json.clone()) })
            }
            Err(RecvError::Lagged(n)) => {
                counters.ws_frames_dropped.fetch_add(n, Ordering::Relaxed);
                Out::Send(Message::Text(json!({"type": "lag", "v": 1, "dropped_frames": n}).to_string().into()))
            }
            Err(RecvError::Closed) => Out::End,
        }
    }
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

/// What the reading half tells the writing half.
enum Control {
    /// A request from the client.
    Text(Utf8Bytes),
    /// Anything else heard from the client (a pong, a ping): it is alive.
    Heard,
    /// Close with this frame: the gateway shuts down, or the credential stopped holding.
    Close(CloseFrame),
}

/// A frame older than this when it is taken means this viewer is behind: take what else is
/// queued for it too, and send it all with one write.
const BEHIND_NS: u64 = 2_000_000;
/// Frames at most per write.
const MAX_BATCH: usize = 32;
/// Frames counted in the shared counter at a time (one atomic add per this many).
const COUNT_EVERY: u64 = 64;
/// A client that takes nothing for this long is gone.
const SEND_LIMIT: Duration = Duration::from_secs(30);

/// `fut` bounded by `limit`, without arming a timer when it completes at once (the common
/// case: a frame fits the socket's buffer): a timer per frame per viewer was a lock taken
/// and released on the runtime's timer wheel for every frame.
pub(super) async fn within<F: std::future::Future>(fut: F, limit: Duration) -> Option<F::Output> {
    let mut fut = std::pin::pin!(fut);
    if let Some(v) = futures::future::poll_immediate(&mut fut).await {
        return Some(v);
    }
    tokio::time::timeout(limit, fut).await.ok()
}

/// Why a live session must close from outside it, once it must: the gateway shuts down
/// (1001), or the session's credential stopped holding (1008, and why). Awaited where a
/// wake-up is rare (the reading half here, a task of its own in `live::foxglove`), never
/// beside every frame: polling a watch takes its notifier's lock, and the gateway's
/// `closing` watch is shared by every session.
pub(super) async fn outside_close(
    mut closing: tokio::sync::watch::Receiver<bool>,
    mut revoked: tokio::sync::watch::Receiver<Option<String>>,
) -> (u16, String) {
    let mut revoked_open = true;
    loop {
        tokio::select! {
            res = closing.changed() => {
                if res.is_err() || *closing.borrow_and_update() {
                    return (1001, "the gateway is shutting down".into());
                }
            }
            res = revoked.changed(), if revoked_open => {
                if res.is_err() {
                    revoked_open = false;
                    continue;
                }
                if let Some(why) = revoked.borrow_and_update().clone() {
                    return (1008, close_reason(&why));
                }
            }
        }
    }
}

/// The reading half: the client's requests, and the reasons to close from outside.
async fn read_half(
    mut rx: SplitStream<WebSocket>,
    ctl: mpsc::Sender<Control>,
    closing: tokio::sync::watch::Receiver<bool>,
    guard: Guard,
) {
    let mut outside = std::pin::pin!(outside_close(closing, guard.revoked.clone()));
    loop {
        let c = tokio::select! {
            (code, reason) = &mut outside => Control::Close(CloseFrame { code, reason: reason.into() }),
            msg = rx.next() => match msg {
                Some(Ok(Message::Text(t))) => Control::Text(t),
                Some(Ok(Message::Close(_)) | Err(_)) | None => return,
                Some(Ok(_)) => Control::Heard,
            }
        };
        let close = matches!(c, Control::Close(_));
        if ctl.send(c).await.is_err() || close {
            return;
        }
    }
}

/// The writing half: frames and events as they come, requests answered, pings. Only
/// per-session channels and this viewer's broadcast receivers are polled per frame.
async fn session(socket: WebSocket, live: Arc<Live>, viewer: Viewer, guard: Guard) {
    let counters = live.counters.clone();
    counters.ws_clients.fetch_add(1, Ordering::Relaxed);
    let (mut tx, rx) = socket.split();
    let (ctl_tx, mut ctl) = mpsc::channel(8);
    let reader = tokio::spawn(read_half(rx, ctl_tx, live.closing.subscribe(), guard));
    let mut sub = Sub { frames: None, binary: false, rig: String::new(), events: None, hidden: false };
    let mut ping = tokio::time::interval(Duration::from_secs(15));
    ping.tick().await;
    let mut last_heard = tokio::time::Instant::now();
    let mut batch: Vec<Message> = Vec::with_capacity(MAX_BATCH);
    let mut uncounted = 0u64;
    let close = loop {
        tokio::select! {
            c = ctl.recv() => match c {
                None => break None,
                Some(Control::Close(frame)) => break Some(frame),
                Some(Control::Heard) => last_heard = tokio::time::Instant::now(),
                Some(Control::Text(t)) => {
                    last_heard = tokio::time::Instant::now();
                    let reply = handle(&live, &mut sub, t.as_str());
                    if tx.send(Message::Text(reply.to_string().into())).await.is_err() {
                        break None;
                    }
                }
            },
            f = recv_frame(&mut sub.frames) => {
                let behind = f.as_ref().is_ok_and(|f| rt_core::rt::clock::monotonic_ns().saturating_sub(f.mono_ns) > BEHIND_NS);
                let mut next = Some(f);
                let mut ended = false;
                while let Some(f) = next.take() {
                    match sub.message(&viewer, f, &counters) {
                        Out::Send(m) => batch.push(m),
                        Out::Skip => {}
                        Out::End => {
                            ended = true;
                            break;
                        }
                    }
                    if behind && batch.len() < MAX_BATCH {
                        next = match sub.frames.as_mut().map(broadcast::Receiver::try_recv) {
                            Some(Ok(f)) => Some(Ok(f)),
                            Some(Err(TryRecvError::Lagged(n))) => Some(Err(RecvError::Lagged(n))),
                            _ => None,
                        };
                    }
                }
                let sent = batch.len() as u64;
                if sent > 0 {
                    let write = async {
                        for m in batch.drain(..) {
                            tx.feed(m).await?;
                        }
                        tx.flush().await
                    };
                    if !matches!(within(write, SEND_LIMIT).await, Some(Ok(()))) {
                        break None;
                    }
                    uncounted += sent;
                    if uncounted >= COUNT_EVERY {
                        counters.ws_frames_sent.fetch_add(std::mem::take(&mut uncounted), Ordering::Relaxed);
                    }
                }
                if ended {
                    break None;
                }
            }
            e = recv_event(&mut sub.events) => {
                match e {
                    Ok(e) if sub.rig.is_empty() || e.rig == sub.rig => {
                        if let Some(json) = e.json_for(&viewer) {
                            if tx.send(Message::Text(json.clone())).await.is_err() {
                                break None;
                            }
                        }
                    }
                    Ok(_) => {}
                    Err(RecvError::Lagged(n)) => {
                        let m = json!({"type": "lag", "v": 1, "dropped_events": n}).to_string();
                        if tx.send(Message::Text(m.into())).await.is_err() {
                            break None;
                        }
                    }
                    Err(RecvError::Closed) => break None,
                }
            }
            _ = ping.tick() => {
                if last_heard.elapsed() > Duration::from_secs(60) {
                    let _ = tx.send(Message::Close(None)).await;
                    break None;
                }
                if tx.send(Message::Ping(axum::body::Bytes::from_static(b"rg"))).await.is_err() {
                    break None;
                }
            }
        }
    };
    counters.ws_frames_sent.fetch_add(uncounted, Ordering::Relaxed);
    reader.abort();
    // Finish the closing handshake (tungstenite queues the reply to a client's close frame
    // until the next write), bounded for a client that takes nothing.
    let _ = tokio::time::timeout(Duration::from_secs(1), async {
        if let Some(frame) = close {
            let _ = tx.send(Message::Close(Some(frame))).await;
        }
        let _ = tx.close().await;
    })
    .await;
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
            sub.hidden = false;
            sub.binary = binary;
            sub.rig = rig.clone();
            sub.events = events.unwrap_or(true).then(|| hub.events.subscribe());
            json!({"type": "subscribed", "v": 1, "rig": rig, "rate_hz": rate, "format": if binary { "binary" } else { "json" }})
        }
    }
}
