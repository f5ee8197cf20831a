//! Full-rate viewers in a process of their own (a bench binary re-run with `--client`):
//! the load of the fan-out bench (`benches/fanout.rs`), and of the pinned-loop bench
//! (`benches/pinned.rs`), which needs live viewers while it measures the loop.
//!
//! N tokio-tungstenite connections (2 worker threads, 4 KiB read buffer), each subscribed at
//! 500 Hz; once all are subscribed it waits 1 s, prints `recording`, records for `--seconds`,
//! and prints one JSON line: samples, losses (tick gaps, lag notices, connections lost) and
//! the latency percentiles (receipt minus the frame's tick time).

#![allow(clippy::print_stdout)]

use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::Message;

use super::{arg, pct, sarg};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Proto {
    /// The gateway's `/api/v1/ws`, JSON or binary frames.
    GwJson,
    GwBinary,
    /// The gateway's `/api/v1/foxglove`: one JSON message per sample.
    GwFoxglove,
    /// The Foxglove SDK's server: the gateway's JSON or binary frame as each message.
    SdkJson,
    SdkBinary,
}

impl Proto {
    pub const ALL: [Proto; 5] = [Proto::GwJson, Proto::SdkJson, Proto::GwBinary, Proto::SdkBinary, Proto::GwFoxglove];
    pub fn name(self) -> &'static str {
        match self {
            Proto::GwJson => "gw-json",
            Proto::GwBinary => "gw-binary",
            Proto::GwFoxglove => "gw-foxglove",
            Proto::SdkJson => "sdk-json",
            Proto::SdkBinary => "sdk-binary",
        }
    }
    pub fn title(self) -> &'static str {
        match self {
            Proto::GwJson => "gateway `/api/v1/ws`, JSON",
            Proto::GwBinary => "gateway `/api/v1/ws`, binary",
            Proto::GwFoxglove => "gateway `/api/v1/foxglove` (JSON per sample)",
            Proto::SdkJson => "Foxglove SDK 0.30.3, JSON",
            Proto::SdkBinary => "Foxglove SDK 0.30.3, binary",
        }
    }
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == s)
    }
    pub fn sdk(self) -> bool {
        matches!(self, Proto::SdkJson | Proto::SdkBinary)
    }
    pub fn foxglove(self) -> bool {
        matches!(self, Proto::SdkJson | Proto::SdkBinary | Proto::GwFoxglove)
    }
    pub fn binary(self) -> bool {
        matches!(self, Proto::GwBinary | Proto::SdkBinary)
    }
}

fn mono_ns() -> u64 {
    rt_core::rt::clock::monotonic_ns()
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

/// The unsigned integer after `"key":` in `b` from `from`, and where it ends.
fn number_after(b: &[u8], key: &[u8], from: usize) -> Option<(u64, usize)> {
    let at = b.get(from..)?.windows(key.len()).position(|w| w == key)? + from + key.len();
    let digits = b[at..].iter().take_while(|c| c.is_ascii_digit()).count();
    let v = std::str::from_utf8(&b[at..at + digits]).ok()?.parse().ok()?;
    Some((v, at + digits))
}

/// (mono_ns or message time, first tick, samples) of one telemetry message.
fn parse(proto: Proto, b: &[u8]) -> Option<(u64, u64, u64)> {
    // Foxglove Message Data: opcode 1, subscription id u32, log time u64, then the payload.
    let (stamp, payload) = if proto.foxglove() {
        if b.len() < 13 || b[0] != 1 {
            return None;
        }
        (u64::from_le_bytes(b[5..13].try_into().ok()?), &b[13..])
    } else {
        (0, b)
    };
    if proto == Proto::GwFoxglove {
        let (tick, _) = number_after(payload, b"\"tick\":", 0)?;
        return Some((stamp, tick, 1));
    }
    if proto.binary() {
        if payload.len() < 28 || &payload[..4] != b"RGT1" || payload[4] != 1 {
            return None;
        }
        let count = u64::from(u32::from_le_bytes(payload[8..12].try_into().ok()?));
        let mono = u64::from_le_bytes(payload[12..20].try_into().ok()?);
        let tick = u64::from_le_bytes(payload[20..28].try_into().ok()?);
        return Some((mono, tick, count));
    }
    let (mono, _) = number_after(payload, b"\"mono_ns\":", 0)?;
    let (first, mut at) = number_after(payload, b"\"tick\":", 0)?;
    let mut n = 1;
    while let Some((_, next)) = number_after(payload, b"\"tick\":", at) {
        n += 1;
        at = next;
    }
    Some((mono, first, n))
}

/// What one step's clients share.
#[derive(Debug, Default)]
struct Shared {
    ready: AtomicUsize,
    failed: AtomicUsize,
    /// 0 connecting, 1 warming up, 2 recording, 3 stop.
    phase: AtomicU8,
    lat: Mutex<Vec<u64>>,
    samples: AtomicUsize,
    lost: AtomicUsize,
}

/// One client's figures: latencies (ns), samples, losses, and the tick it expects next.
#[derive(Debug, Default)]
struct Tally {
    lat: Vec<u64>,
    samples: u64,
    lost: u64,
    next_tick: Option<u64>,
}

impl Tally {
    fn add(&mut self, proto: Proto, msg: &[u8]) {
        let Some((stamp, tick, n)) = parse(proto, msg) else { return };
        let now = if proto == Proto::GwFoxglove { unix_ns() } else { mono_ns() };
        self.lat.push(now.saturating_sub(stamp));
        if let Some(want) = self.next_tick {
            self.lost += tick.saturating_sub(want);
        }
        self.next_tick = Some(tick + n);
        self.samples += n;
    }
}

async fn viewer(url: String, token: String, proto: Proto, s: Arc<Shared>) {
    let mut req = url.into_client_request().unwrap();
    if !proto.sdk() {
        req.headers_mut().insert("authorization", format!("Bearer {token}").parse().unwrap());
    }
    if proto.foxglove() {
        let sub = if proto.sdk() { "foxglove.sdk.v1" } else { "foxglove.websocket.v1" };
        req.headers_mut().insert("sec-websocket-protocol", sub.parse().unwrap());
    }
    let cfg = WebSocketConfig::default().read_buffer_size(4096);
    let mut ws = None;
    for _ in 0..5 {
        match tokio_tungstenite::connect_async_with_config(req.clone(), Some(cfg), false).await {
            Ok((w, _)) => {
                ws = Some(w);
                break;
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
    let Some(mut ws) = ws else {
        s.failed.fetch_add(1, Relaxed);
        return;
    };
    if !proto.foxglove() {
        let format = if proto.binary() { "binary" } else { "json" };
        let sub = json!({"op": "subscribe", "rig": "sim", "rate_hz": 500, "format": format, "events": false});
        if ws.send(Message::Text(sub.to_string().into())).await.is_err() {
            s.failed.fetch_add(1, Relaxed);
            return;
        }
    }
    let topic = match proto {
        Proto::SdkJson => "/sim/json",
        Proto::SdkBinary => "/sim/binary",
        _ => "/rigs/sim/samples",
    };
    let mut tally = Tally { lat: Vec::with_capacity(1 << 14), ..Tally::default() };
    let mut subscribed = false;
    loop {
        let phase = s.phase.load(Relaxed);
        if phase >= 3 {
            break;
        }
        let msg = match tokio::time::timeout(Duration::from_millis(250), ws.next()).await {
            Ok(Some(Ok(m))) => m,
            Ok(_) => {
                if phase >= 2 {
                    tally.lost += 1; // a connection lost while recording
                }
                break;
            }
            Err(_) => continue,
        };
        match msg {
            Message::Text(t) => {
                if !subscribed {
                    let t = t.as_str();
                    if proto.foxglove() && t.contains("\"op\":\"advertise\"") {
                        let v: Value = serde_json::from_str(t).unwrap_or_default();
                        let id = v["channels"].as_array().and_then(|c| c.iter().find(|c| c["topic"] == topic));
                        if let Some(id) = id.and_then(|c| c["id"].as_u64()) {
                            let sub = json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": id}]});
                            if ws.send(Message::Text(sub.to_string().into())).await.is_err() {
                                break;
                            }
                            subscribed = true;
                            s.ready.fetch_add(1, Relaxed);
                        }
                    } else if !proto.foxglove() && t.contains("\"type\":\"subscribed\"") {
                        subscribed = true;
                        s.ready.fetch_add(1, Relaxed);
                    }
                } else if phase == 2 && proto == Proto::GwJson && t.as_str().starts_with("{\"type\":\"samples\"") {
                    tally.add(proto, t.as_bytes());
                } else if phase == 2 && t.as_str().contains("\"type\":\"lag\"") {
                    let (n, _) = number_after(t.as_bytes(), b"\"dropped_frames\":", 0).unwrap_or((1, 0));
                    tally.lost += n;
                }
            }
            Message::Binary(b) if phase == 2 => tally.add(proto, &b),
            _ => {}
        }
    }
    s.lat.lock().unwrap().extend(tally.lat);
    s.samples.fetch_add(tally.samples as usize, Relaxed);
    s.lost.fetch_add(tally.lost as usize, Relaxed);
    let _ = tokio::time::timeout(Duration::from_secs(1), ws.close(None)).await;
}

/// `--client`: N viewers of `--url`; prints one JSON line of figures.
pub fn client_main() {
    let proto = Proto::from_name(&sarg("--proto").expect("--proto")).expect("a known --proto");
    let url = sarg("--url").expect("--url");
    let token = sarg("--token").unwrap_or_default();
    let (n, secs) = (arg("--n", 10) as usize, arg("--seconds", 5));
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let out = rt.block_on(async move {
        let s = Arc::new(Shared::default());
        let mut tasks = Vec::with_capacity(n);
        for i in 0..n {
            tasks.push(tokio::spawn(viewer(url.clone(), token.clone(), proto, s.clone())));
            // Connect in waves, not all N handshakes at once.
            if i % 50 == 49 {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
        let deadline = Instant::now() + Duration::from_secs(60);
        while s.ready.load(Relaxed) + s.failed.load(Relaxed) < n && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let ready = s.ready.load(Relaxed);
        s.phase.store(1, Relaxed);
        tokio::time::sleep(Duration::from_secs(1)).await;
        let t0 = Instant::now();
        s.phase.store(2, Relaxed);
        println!("recording");
        tokio::time::sleep(Duration::from_secs(secs)).await;
        s.phase.store(3, Relaxed);
        let dt = t0.elapsed().as_secs_f64();
        for t in tasks {
            let _ = t.await;
        }
        let mut v = std::mem::take(&mut *s.lat.lock().unwrap());
        json!({
            "clients": n, "ready": ready, "seconds": dt,
            "samples": s.samples.load(Relaxed), "lost": s.lost.load(Relaxed) + (n - ready),
            "p50": pct(&mut v, 0.5), "p99": pct(&mut v, 0.99), "p999": pct(&mut v, 0.999), "max": pct(&mut v, 1.0),
        })
    });
    println!("{out}");
}
