//! `/api/v1/foxglove`: the rigs' live samples and events in the Foxglove WebSocket protocol
//! (subprotocols `foxglove.sdk.v1` and `foxglove.websocket.v1`), so that Foxglove, and
//! PlotJuggler through its Foxglove bridge plugin, open a rig without a line of our code.
//!
//! It is a viewer of the same hub as `/api/v1/ws` (`live::hub`): the same credential, the
//! same per-viewer rule (an experiment's samples and events reach only who may read its
//! record), the same back-pressure (a broadcast receiver per subscription: a slow client
//! loses the oldest batches, told in a `status` warning, and never holds up the hub).
//!
//! Channels, three per rig (rigs sorted by name, `i` from 0), all JSON with a JSON Schema:
//!
//! ```text
//!     3i+1  /rigs/{rig}/samples  rig_gateway.LiveSample  one message per 500 Hz sample
//!     3i+2  /rigs/{rig}/events   rig_gateway.Event       an experiment's events
//!     3i+3  /rigs/{rig}/status   rig_gateway.Event       the rig's state, lease and slot events
//!     3n+1+k /rigs/{rig}/camera  foxglove.CompressedImage the k-th camera's frames (n rigs)
//! ```
//!
//! A camera's frames (JPEG, base64 in JSON) are stamped with the time they arrived, on the
//! samples' clock; they follow the camera's rules (`live::camera`): during a slot only its
//! holder and staff get them, and a frame of another user's run is withheld.
//!
//! A sample's timestamp is its tick's time (CLOCK_MONOTONIC mapped to UNIX ns); an event's
//! is when it was sent. The connection also gets `status` messages: a warning to a slot's
//! holder before the slot ends (`booking-ending`), an error when a subscribed rig trips, an
//! info while an experiment's samples are withheld from this viewer, a warning when it fell
//! behind. On shutdown every channel is unadvertised before the close frame.

pub mod protocol;

use std::collections::{HashMap, HashSet};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use futures::{SinkExt, StreamExt};
use tokio::sync::broadcast::error::RecvError;
use tokio_stream::wrappers::errors::BroadcastStreamRecvError;
use tokio_stream::wrappers::BroadcastStream;
use tokio_stream::StreamMap;

use self::protocol::{Channel, ClientMsg, ServerMsg, ERROR, INFO, WARNING};
use super::hub::{Event, Live, SampleMessages, Viewer};

/// What a channel carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Kind {
    Samples,
    Events,
    Status,
    Camera,
}

/// Why a viewer may not see a rig's camera now (None: it may): the lease, asked per frame.
pub type CameraGate = Arc<dyn Fn(&str) -> Option<String> + Send + Sync>;

/// The rigs' cameras, for a session.
#[derive(Clone)]
pub struct Video {
    pub cameras: HashMap<String, Arc<super::camera::Camera>>,
    pub gate: CameraGate,
}

impl std::fmt::Debug for Video {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Video").field("cameras", &self.cameras.len()).finish_non_exhaustive()
    }
}

/// The channels of the gateway's rigs: (id, rig, kind), and the advertisement.
#[derive(Debug)]
struct Channels {
    list: Vec<(u32, String, Kind)>,
    advertised: Vec<Channel>,
}

impl Channels {
    fn of(live: &Live, video: &Video) -> Self {
        let mut rigs: Vec<&String> = live.rigs.keys().collect();
        rigs.sort();
        let (sample, event) = (crate::sample_schema::live_sample(), crate::sample_schema::event());
        let mut list = Vec::new();
        let mut advertised = Vec::new();
        let n = rigs.len() as u32;
        let with_camera: Vec<String> =
            rigs.iter().filter(|r| video.cameras.contains_key(r.as_str())).map(|r| r.to_string()).collect();
        for (i, rig) in rigs.into_iter().enumerate() {
            let base = 3 * i as u32;
            for (id, kind, topic, name, schema) in [
                (base + 1, Kind::Samples, "samples", crate::sample_schema::LIVE_SAMPLE, &sample),
                (base + 2, Kind::Events, "events", crate::sample_schema::EVENT, &event),
                (base + 3, Kind::Status, "status", crate::sample_schema::EVENT, &event),
            ] {
                list.push((id, rig.clone(), kind));
                advertised.push(Channel {
                    id,
                    topic: format!("/rigs/{rig}/{topic}"),
                    encoding: "json".into(),
                    schema_name: name.into(),
                    schema: schema.clone(),
                    schema_encoding: "jsonschema".into(),
                });
            }
        }
        for (k, rig) in with_camera.iter().enumerate() {
            let id = 3 * n + 1 + k as u32;
            list.push((id, rig.clone(), Kind::Camera));
            advertised.push(Channel {
                id,
                topic: format!("/rigs/{rig}/camera"),
                encoding: "json".into(),
                schema_name: "foxglove.CompressedImage".into(),
                schema: crate::export::mcap::COMPRESSED_IMAGE.into(),
                schema_encoding: "jsonschema".into(),
            });
        }
        Self { list, advertised }
    }

    fn get(&self, id: u32) -> Option<(&str, Kind)> {
        self.list.iter().find(|c| c.0 == id).map(|c| (c.1.as_str(), c.2))
    }

    fn id(&self, rig: &str, kind: Kind) -> Option<u32> {
        self.list.iter().find(|c| c.1 == rig && c.2 == kind).map(|c| c.0)
    }
}

/// `ws` with the Foxglove subprotocol chosen (the SDK's name first), or None if the client
/// offered neither.
pub fn choose(ws: WebSocketUpgrade) -> Option<WebSocketUpgrade> {
    let ws = ws.protocols(protocol::SUBPROTOCOLS);
    ws.selected_protocol().is_some().then_some(ws)
}

/// Starts the session of `viewer` once the upgrade completes (the route is `http/ws.rs`);
/// `ws` has its subprotocol chosen ([`choose`]).
pub fn upgrade(
    ws: WebSocketUpgrade,
    live: Arc<Live>,
    viewer: Viewer,
    guard: super::guard::Guard,
    video: Video,
) -> Response {
    // Same limits as `/api/v1/ws`.
    super::ws::limited(ws).on_upgrade(move |socket| async move {
        live.counters.foxglove_clients.fetch_add(1, Ordering::Relaxed);
        let counters = live.counters.clone();
        Session::new(live, viewer, guard, video).run(socket).await;
        counters.foxglove_clients.fetch_sub(1, Ordering::Relaxed);
    })
}

/// The writing half of a session's socket.
type Tx = futures::stream::SplitSink<WebSocket, Message>;

/// What the reading half hands the session.
enum Incoming {
    Text(axum::extract::ws::Utf8Bytes),
    Binary,
    /// A ping, a pong: the client is alive.
    Heard,
}

/// The reading half: every client message, until the client closes or goes.
async fn read_client(mut rx: futures::stream::SplitStream<WebSocket>, ctl: tokio::sync::mpsc::Sender<Incoming>) {
    while let Some(Ok(msg)) = rx.next().await {
        let m = match msg {
            Message::Text(t) => Incoming::Text(t),
            Message::Binary(_) => Incoming::Binary,
            Message::Close(_) => return,
            _ => Incoming::Heard,
        };
        if ctl.send(m).await.is_err() {
            return;
        }
    }
}

/// A task aborted when its handle is dropped (the session's outside-close watcher).
struct AbortOnDrop<T>(tokio::task::JoinHandle<T>);

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

impl<T> std::future::Future for AbortOnDrop<T> {
    type Output = Result<T, tokio::task::JoinError>;
    fn poll(mut self: std::pin::Pin<&mut Self>, cx: &mut std::task::Context<'_>) -> std::task::Poll<Self::Output> {
        std::pin::Pin::new(&mut self.0).poll(cx)
    }
}

/// One client's subscriptions.
struct Session {
    live: Arc<Live>,
    viewer: Viewer,
    channels: Channels,
    /// subscription id -> channel id.
    subs: HashMap<u32, u32>,
    /// The samples of each subscribed samples channel, by channel id.
    samples: StreamMap<u32, BroadcastStream<Arc<SampleMessages>>>,
    /// Samples channels whose rig's experiment is being withheld from this viewer (told once).
    hidden: HashSet<u32>,
    /// The session's credential, re-checked while it streams (`live::guard`).
    guard: super::guard::Guard,
    video: Video,
    /// The frames of each subscribed camera channel, by channel id.
    frames: StreamMap<u32, tokio_stream::wrappers::WatchStream<Option<Arc<super::camera::CamFrame>>>>,
}

/// Why a session ends.
enum End {
    Client,
    /// From outside (`ws::outside_close`): the gateway shuts down (1001), or the credential
    /// stopped holding (1008: revoked, the user disabled, logged out).
    Outside(u16, String),
}

impl Session {
    fn new(live: Arc<Live>, viewer: Viewer, guard: super::guard::Guard, video: Video) -> Self {
        let channels = Channels::of(&live, &video);
        Self {
            live,
            viewer,
            channels,
            subs: HashMap::new(),
            samples: StreamMap::new(),
            hidden: HashSet::new(),
            guard,
            video,
            frames: StreamMap::new(),
        }
    }

    fn sub_of(&self, channel: u32) -> Option<u32> {
        self.subs.iter().find(|(_, c)| **c == channel).map(|(s, _)| *s)
    }

    async fn run(mut self, socket: WebSocket) {
        // Two halves, as `/api/v1/ws`: the client's messages are read on a task of their own,
        // so that sending a frame never polls the socket for reading (a 4 KiB buffer zeroed
        // and a waker registered per frame per viewer).
        let (mut socket, rx) = socket.split();
        let (ctl_tx, ctl) = tokio::sync::mpsc::channel(8);
        let _reader = AbortOnDrop(tokio::spawn(read_client(rx, ctl_tx)));
        let end = self.serve(&mut socket, ctl).await;
        let close = match end {
            End::Client => None,
            End::Outside(code, reason) => Some((code, reason)),
        };
        if let Some((code, reason)) = close {
            let ids = self.channels.advertised.iter().map(|c| c.id).collect();
            let _ = socket.send(text(&ServerMsg::Unadvertise { channel_ids: ids })).await;
            let frame = axum::extract::ws::CloseFrame { code, reason: reason.into() };
            let _ = socket.send(Message::Close(Some(frame))).await;
        }
        let _ = tokio::time::timeout(Duration::from_secs(1), socket.close()).await;
    }

    async fn serve(&mut self, socket: &mut Tx, mut ctl: tokio::sync::mpsc::Receiver<Incoming>) -> End {
        let mut rigs: Vec<&String> = self.live.rigs.keys().collect();
        rigs.sort();
        let info = ServerMsg::ServerInfo {
            name: format!("rig-gateway {}", env!("CARGO_PKG_VERSION")),
            capabilities: Vec::new(),
            supported_encodings: Vec::new(),
            metadata: [
                ("rigs".to_string(), rigs.iter().map(|r| r.as_str()).collect::<Vec<_>>().join(",")),
                ("viewer".to_string(), self.viewer.name.clone()),
                ("sample_period_s".to_string(), rt_core::params::TS.to_string()),
            ]
            .into(),
            session_id: self.live.unix_ns(0).to_string(),
        };
        let advertise = ServerMsg::Advertise { channels: self.channels.advertised.clone() };
        if socket.send(text(&info)).await.is_err() || socket.send(text(&advertise)).await.is_err() {
            return End::Client;
        }
        let mut events = self.live.events.subscribe();
        // Shutdown and revocation on a task of their own: polled per frame here, their
        // watches would take a lock every time (see `ws::outside_close`).
        let outside = tokio::spawn(super::ws::outside_close(self.live.closing.subscribe(), self.guard.revoked.clone()));
        let outside = AbortOnDrop(outside);
        let mut ping = tokio::time::interval(Duration::from_secs(15));
        ping.tick().await;
        let mut last_heard = tokio::time::Instant::now();
        let mut outside = std::pin::pin!(outside);
        loop {
            tokio::select! {
                r = &mut outside => {
                    return match r {
                        Ok((code, reason)) => End::Outside(code, reason),
                        Err(_) => End::Client,
                    };
                }
                msg = ctl.recv() => {
                    let Some(msg) = msg else { return End::Client };
                    last_heard = tokio::time::Instant::now();
                    let replies = match msg {
                        Incoming::Text(t) => self.handle(t.as_str()),
                        Incoming::Binary => vec![ServerMsg::status(ERROR,
                            "binary client messages are not supported: this server has no clientPublish or services", None)],
                        Incoming::Heard => Vec::new(),
                    };
                    for r in replies {
                        if socket.send(text(&r)).await.is_err() {
                            return End::Client;
                        }
                    }
                }
                Some((channel, m)) = self.samples.next(), if !self.samples.is_empty() => {
                    if !self.samples_out(socket, channel, m).await {
                        return End::Client;
                    }
                }
                Some((channel, f)) = self.frames.next(), if !self.frames.is_empty() => {
                    if !self.frame_out(socket, channel, f).await {
                        return End::Client;
                    }
                }
                e = events.recv() => {
                    match e {
                        Ok(e) => {
                            if !self.event_out(socket, &e).await {
                                return End::Client;
                            }
                        }
                        Err(RecvError::Lagged(n)) => {
                            let m = ServerMsg::status(WARNING, format!("this connection fell behind and lost {n} events"), Some("lag".into()));
                            if socket.send(text(&m)).await.is_err() {
                                return End::Client;
                            }
                        }
                        Err(RecvError::Closed) => return End::Outside(1001, "the gateway is shutting down".into()),
                    }
                }
                _ = ping.tick() => {
                    if last_heard.elapsed() > Duration::from_secs(60) {
                        return End::Client;
                    }
                    if socket.send(Message::Ping(axum::body::Bytes::from_static(b"rg"))).await.is_err() {
                        return End::Client;
                    }
                }
            }
        }
    }

    /// Acts on a client message; the status replies.
    fn handle(&mut self, text: &str) -> Vec<ServerMsg> {
        let msg = match protocol::parse_client(text) {
            Ok(m) => m,
            Err(e) => return vec![ServerMsg::status(ERROR, e, None)],
        };
        let mut out = Vec::new();
        match msg {
            ClientMsg::Subscribe { subscriptions } => {
                for s in subscriptions {
                    let Some((rig, kind)) = self.channels.get(s.channel_id) else {
                        let ids: Vec<u32> = self.channels.advertised.iter().map(|c| c.id).collect();
                        out.push(ServerMsg::status(
                            ERROR,
                            format!("subscribe: channelId {} was not advertised (channels: {ids:?})", s.channel_id),
                            None,
                        ));
                        continue;
                    };
                    if self.subs.contains_key(&s.id) {
                        out.push(ServerMsg::status(
                            ERROR,
                            format!("subscribe: subscription id {} is already in use; unsubscribe it first", s.id),
                            None,
                        ));
                        continue;
                    }
                    if let Some(other) = self.sub_of(s.channel_id) {
                        out.push(ServerMsg::status(
                            ERROR,
                            format!("subscribe: channel {} is already subscribed (subscription {other})", s.channel_id),
                            None,
                        ));
                        continue;
                    }
                    if kind == Kind::Samples {
                        let rx = self.live.rigs[rig].per_sample.subscribe();
                        self.samples.insert(s.channel_id, BroadcastStream::new(rx));
                    }
                    if kind == Kind::Camera {
                        if let Some(cam) = self.video.cameras.get(rig) {
                            let rx = cam.subscribe(1);
                            self.frames.insert(s.channel_id, tokio_stream::wrappers::WatchStream::new(rx));
                        }
                    }
                    self.subs.insert(s.id, s.channel_id);
                }
            }
            ClientMsg::Unsubscribe { subscription_ids } => {
                for id in subscription_ids {
                    if let Some(ch) = self.subs.remove(&id) {
                        self.samples.remove(&ch);
                        self.frames.remove(&ch);
                    }
                }
            }
        }
        out
    }

    /// Sends a batch of samples, one Message Data frame each, in one flush. False: the
    /// client is gone (or took nothing for 30 s).
    async fn samples_out(
        &mut self,
        socket: &mut Tx,
        channel: u32,
        m: Result<Arc<SampleMessages>, BroadcastStreamRecvError>,
    ) -> bool {
        let Some(sub) = self.sub_of(channel) else { return true };
        // The rig's name, for a status only (not per batch).
        let rig = |me: &Self| me.channels.get(channel).map_or_else(String::new, |c| c.0.to_string());
        let m = match m {
            Ok(m) => m,
            Err(BroadcastStreamRecvError::Lagged(n)) => {
                self.live.counters.foxglove_frames_dropped.fetch_add(n, Ordering::Relaxed);
                let rig = rig(self);
                let s = ServerMsg::status(
                    WARNING,
                    format!("{rig}: this connection fell behind and lost the oldest {n} batches of samples"),
                    Some(format!("lag-{rig}")),
                );
                return socket.send(text(&s)).await.is_ok();
            }
        };
        if !super::hub::sees(&self.viewer, m.audience.as_deref()) {
            if self.hidden.insert(channel) {
                let rig = rig(self);
                let s = ServerMsg::status(
                    INFO,
                    format!("{rig} is running another user's experiment: its samples are private until it ends"),
                    Some(format!("hidden-{rig}")),
                );
                return socket.send(text(&s)).await.is_ok();
            }
            return true;
        }
        self.hidden.remove(&channel);
        let n = m.messages.len() as u64;
        let send = async {
            for (ts, json) in &m.messages {
                socket.feed(Message::Binary(protocol::message_data(sub, *ts, json).into())).await?;
            }
            socket.flush().await
        };
        match super::ws::within(send, Duration::from_secs(30)).await {
            Some(Ok(())) => {
                self.live.counters.foxglove_messages_sent.fetch_add(n, Ordering::Relaxed);
                true
            }
            _ => false,
        }
    }

    /// Sends a camera frame, if this viewer may see it now (else says why, once). False: the
    /// client is gone.
    async fn frame_out(&mut self, socket: &mut Tx, channel: u32, f: Option<Arc<super::camera::CamFrame>>) -> bool {
        let Some(sub) = self.sub_of(channel) else { return true };
        let Some(f) = f else { return true };
        let rig = self.channels.get(channel).map_or_else(String::new, |c| c.0.to_string());
        let why = (self.video.gate)(&rig).or_else(|| {
            (!super::hub::sees(&self.viewer, f.audience.as_deref()))
                .then(|| format!("{rig} is running another user's experiment: its video is private until it ends"))
        });
        if let Some(why) = why {
            if self.hidden.insert(channel) {
                let s = ServerMsg::status(INFO, why, Some(format!("camera-{rig}")));
                return socket.send(text(&s)).await.is_ok();
            }
            return true;
        }
        self.hidden.remove(&channel);
        let ts = self.live.unix_ns(f.mono_ns);
        let payload = crate::export::mcap::compressed_image(ts, &f.jpeg);
        let frame = protocol::message_data(sub, ts, &payload);
        match tokio::time::timeout(Duration::from_secs(30), socket.send(Message::Binary(frame.into()))).await {
            Ok(Ok(())) => {
                self.live.counters.foxglove_messages_sent.fetch_add(1, Ordering::Relaxed);
                true
            }
            _ => false,
        }
    }

    /// Sends an event on its channel if subscribed, and the `status` it calls for.
    async fn event_out(&mut self, socket: &mut Tx, e: &Event) -> bool {
        let Some(json) = e.json_for(&self.viewer) else { return true };
        let kind = if e.experiment.is_none() || e.frame.event == "rig-state" { Kind::Status } else { Kind::Events };
        let channel = self.channels.id(&e.rig, kind);
        let watching = self.subs.values().any(|c| self.channels.get(*c).is_some_and(|(r, _)| r == e.rig));
        if let Some(sub) = channel.and_then(|c| self.sub_of(c)) {
            let ts = u64::try_from(super::hub::unix_now_ns()).unwrap_or(0);
            let frame = protocol::message_data(sub, ts, json.as_bytes());
            if socket.send(Message::Binary(frame.into())).await.is_err() {
                return false;
            }
            self.live.counters.foxglove_messages_sent.fetch_add(1, Ordering::Relaxed);
        }
        let status = match e.frame.event.as_str() {
            // Sent to the slot's holder (and staff): only the holder is told in a status.
            "booking-ending" if e.audience.as_ref().is_some_and(|a| a.owner == self.viewer.name) => {
                let d = &e.frame.detail;
                let secs = d["seconds_left"].as_f64().unwrap_or(0.0).round();
                let extend = if d["extendable"].as_bool() == Some(true) {
                    " (it can be extended: POST /api/v1/bookings/{id}/extend)"
                } else {
                    ""
                };
                Some(ServerMsg::status(
                    WARNING,
                    format!(
                        "your slot on {} ends in {secs} s, at {}{extend}",
                        e.rig,
                        d["ends_at"].as_str().unwrap_or("?")
                    ),
                    Some(format!("booking-ending-{}", d["booking"])),
                ))
            }
            "trip" if watching => Some(ServerMsg::status(
                ERROR,
                format!("{}: safety trip: {}", e.rig, e.frame.detail["cause"].as_str().unwrap_or("see the event")),
                Some(format!("trip-{}", e.rig)),
            )),
            _ => None,
        };
        match status {
            Some(s) => socket.send(text(&s)).await.is_ok(),
            None => true,
        }
    }
}

fn text(m: &ServerMsg) -> Message {
    Message::Text(m.to_json().into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_channels_per_rig_with_stable_ids() {
        let live = Live::new(&["sim".to_string(), "bench".to_string()]);
        let c = Channels::of(&live, &Video { cameras: HashMap::new(), gate: Arc::new(|_: &str| None) });
        let topics: Vec<(u32, &str)> = c.advertised.iter().map(|c| (c.id, c.topic.as_str())).collect();
        assert_eq!(
            topics,
            vec![
                (1, "/rigs/bench/samples"),
                (2, "/rigs/bench/events"),
                (3, "/rigs/bench/status"),
                (4, "/rigs/sim/samples"),
                (5, "/rigs/sim/events"),
                (6, "/rigs/sim/status")
            ]
        );
        assert_eq!(c.get(4), Some(("sim", Kind::Samples)));
        assert_eq!(c.id("bench", Kind::Status), Some(3));
    }

    /// The live schema names exactly the fields of a live sample message.
    #[test]
    fn the_live_schema_names_the_fields_a_sample_carries() {
        let schema: serde_json::Value = serde_json::from_str(&crate::sample_schema::live_sample()).unwrap();
        let l = rt_core::rt::LoopSample {
            tick: 3,
            wake_ns: 0,
            experiment: 1,
            phase: rt_core::rt::Phase::Running,
            sample: rt_core::sample::Sample::default(),
        };
        let msg = serde_json::to_value(super::super::wire::WireSample::from(&l)).unwrap();
        let mut got: Vec<&String> = msg.as_object().unwrap().keys().collect();
        let mut want: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
        got.sort();
        want.sort();
        assert_eq!(got, want);
    }
}
