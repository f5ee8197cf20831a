//! The tools' figures (issue: Foxglove, MCAP, Python). Prints tables; no assertions.
//!
//!     cargo bench -p server --bench foxglove -- [--seconds 5] [--min-clients 25] [--max-clients 3200]
//!
//! Starts the real `rig-gateway` binary (release) on loopback with the paced `sim` rig
//! (SCHED_FIFO 50 if allowed), viewers authenticated as a student (the per-viewer filter's
//! costlier path), and measures in one run:
//! * fan-out at full rate, the gateway's own WebSocket (`/api/v1/ws`, binary frames, the
//!   dashboard's format) beside the Foxglove endpoint (`/api/v1/foxglove`, one JSON Message
//!   Data per sample): N clients each receiving every 500 Hz sample during a paced
//!   experiment, latency = receipt - the tick's time (own WS: CLOCK_MONOTONIC against the
//!   frame's `mono_ns`; Foxglove: the wall clock against the message's timestamp, the tick
//!   mapped to UNIX time by the gateway); N doubles until p99 passes 50 ms, then is bisected
//!   to a step of 25. The clients run in the bench's process on the same 2 cores, and read
//!   only the header bytes they need.
//! * export of a 60 s record (30 000 samples): MCAP, CSV and JSON, whole body received, the
//!   median of 5.
#![allow(clippy::print_stdout)]

mod support;

use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures::{SinkExt, StreamExt};
use serde_json::{json, Value};
use support::*;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::Message;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Proto {
    Own,
    Foxglove,
}

/// What one step's clients share: how many are subscribed; the phase (0 connecting,
/// 1 recording, 2 stop); their latencies (ns) and message counts.
#[derive(Debug, Default)]
struct Step {
    ready: AtomicUsize,
    phase: AtomicU8,
    lat: Mutex<Vec<u64>>,
    samples: AtomicUsize,
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

async fn viewer(base: String, token: String, proto: Proto, step: Arc<Step>) {
    let path = if proto == Proto::Own { "/api/v1/ws" } else { "/api/v1/foxglove" };
    let mut req = format!("{base}{path}").into_client_request().unwrap();
    req.headers_mut().insert("authorization", format!("Bearer {token}").parse().unwrap());
    if proto == Proto::Foxglove {
        req.headers_mut().insert("sec-websocket-protocol", "foxglove.websocket.v1".parse().unwrap());
    }
    // tungstenite zero-fills its read buffer before every read; keep it small (see live.rs).
    let cfg = WebSocketConfig::default().read_buffer_size(8192);
    let Ok((mut ws, _)) = tokio_tungstenite::connect_async_with_config(req, Some(cfg), false).await else { return };
    let sub = match proto {
        Proto::Own => json!({"op": "subscribe", "rig": "sim", "rate_hz": 500, "format": "binary", "events": false}),
        Proto::Foxglove => json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 4}]}),
    };
    if proto == Proto::Own && ws.send(Message::Text(sub.to_string().into())).await.is_err() {
        return;
    }
    let mut mine = Vec::with_capacity(8192);
    let mut count = 0;
    let mut subscribed = false;
    while step.phase.load(Relaxed) < 2 {
        match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                let ready = match proto {
                    Proto::Own => t.contains("\"type\":\"subscribed\""),
                    // The advertisement lists the channels: subscribe to sim's samples (id 4:
                    // rigs sorted, `fast` first).
                    Proto::Foxglove => t.contains("\"op\":\"advertise\""),
                };
                if ready && !subscribed {
                    subscribed = true;
                    if proto == Proto::Foxglove && ws.send(Message::Text(sub.to_string().into())).await.is_err() {
                        return;
                    }
                    step.ready.fetch_add(1, Relaxed);
                }
            }
            Ok(Some(Ok(Message::Binary(b)))) => {
                if step.phase.load(Relaxed) != 1 {
                    continue;
                }
                match proto {
                    Proto::Own if b.len() >= 20 => {
                        let mono = u64::from_le_bytes(b[12..20].try_into().unwrap());
                        mine.push(rt_core::rt::clock::monotonic_ns().saturating_sub(mono));
                        count += u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize;
                    }
                    Proto::Foxglove if b.len() >= 13 => {
                        let ts = u64::from_le_bytes(b[5..13].try_into().unwrap());
                        mine.push(unix_ns().saturating_sub(ts));
                        count += 1;
                    }
                    _ => {}
                }
            }
            Ok(Some(Ok(_))) | Err(_) => {}
            _ => break,
        }
    }
    step.lat.lock().unwrap().extend(mine);
    step.samples.fetch_add(count, Relaxed);
    let _ = ws.close(None).await;
}

struct Figures {
    samples: usize,
    per_s: f64,
    p50: f64,
    p99: f64,
    max: f64,
    overruns: u64,
}

async fn fan_out(
    gw: &Gateway,
    c: &reqwest::Client,
    admin: &reqwest::Client,
    token: &str,
    proto: Proto,
    n: u64,
    secs: u64,
) -> Figures {
    let step = Arc::new(Step::default());
    let tasks: Vec<_> =
        (0..n).map(|_| tokio::spawn(viewer(gw.ws_base(), token.to_string(), proto, step.clone()))).collect();
    let deadline = Instant::now() + Duration::from_secs(60);
    while step.ready.load(Relaxed) < n as usize && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let before = overruns(admin, &gw.url).await;
    let t0 = Instant::now();
    step.phase.store(1, Relaxed);
    let id = run_exp(c, &gw.url, "sim", secs as f64).await;
    wait_done(c, &gw.url, id).await;
    step.phase.store(2, Relaxed);
    let dt = t0.elapsed().as_secs_f64();
    let during = overruns(admin, &gw.url).await - before;
    for t in tasks {
        let _ = t.await;
    }
    let mut v = std::mem::take(&mut *step.lat.lock().unwrap());
    let samples = step.samples.load(Relaxed);
    Figures {
        samples,
        per_s: samples as f64 / dt,
        p50: pct(&mut v, 0.5),
        p99: pct(&mut v, 0.99),
        max: pct(&mut v, 1.0),
        overruns: during,
    }
}

async fn export_time(c: &reqwest::Client, base: &str, id: i64, format: &str) -> (f64, f64, usize) {
    let mut times = Vec::new();
    let mut first = Vec::new();
    let mut size = 0;
    for _ in 0..5 {
        let t0 = Instant::now();
        let r = c.get(format!("{base}/api/v1/experiments/{id}/samples?format={format}")).send().await.unwrap();
        assert!(r.status().is_success(), "{}", r.status());
        let mut body = r.bytes_stream();
        let mut n = 0;
        let mut t_first = None;
        while let Some(chunk) = body.next().await {
            n += chunk.unwrap().len();
            t_first.get_or_insert_with(|| t0.elapsed().as_secs_f64());
        }
        times.push(t0.elapsed().as_secs_f64());
        first.push(t_first.unwrap_or(0.0));
        size = n;
    }
    times.sort_by(f64::total_cmp);
    first.sort_by(f64::total_cmp);
    (times[2] * 1e3, first[2] * 1e3, size)
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let secs = arg("--seconds", 5);
    let max_clients = arg("--max-clients", 3200);
    let toml = "[[rigs]]\nid = \"sim\"\n[[rigs]]\nid = \"fast\"\npacing = \"unpaced\"\n\
                [quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n";
    let gw = support::start("foxglove", toml, &["--zenoh-listen", "off"]);
    let admin = client_with(&gw.token);
    gw.cli(&["user", "add", "ada", "--role", "student"]);
    let token = gw.cli(&["token", "create", "--user", "ada"]);
    let c = client_with(&token);
    println!("# Foxglove and MCAP benchmarks (gateway pid {}, release; viewers: a student)", gw.pid());
    println!();
    println!(
        "| fan-out at full rate ({secs} s paced run) | clients | samples received | p50 ms | p99 ms | max ms | loop overruns |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut largest = Vec::new();
    for (proto, name) in [(Proto::Own, "own WebSocket (binary)"), (Proto::Foxglove, "Foxglove (JSON per sample)")] {
        let row = |n: u64, f: &Figures| {
            println!(
                "| {name} | {n} | {} ({:.0}/s) | {:.3} | {:.3} | {:.3} | {} |",
                f.samples, f.per_s, f.p50, f.p99, f.max, f.overruns
            );
            f.p99 <= 50.0
        };
        let (gw, c, admin, token, row) = (&gw, &c, &admin, &token, &row);
        let probe = move |n| async move { row(n, &fan_out(gw, c, admin, token, proto, n, secs).await) };
        let (pass, fail) = largest_passing(arg("--min-clients", 25), max_clients, 25, probe).await;
        largest.push(match fail {
            Some(f) => format!("{name}: **{pass}** ({f} failed)"),
            None => format!("{name}: **>= {pass}** (stopped at --max-clients {max_clients})"),
        });
    }
    println!();
    println!("Largest N with p99 <= 50 ms: {}.", largest.join("; "));

    // Export of a 60 s record.
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "duration_s": 60, "pacing": "batch"})).await;
    let rec: Value = wait_done(&c, &gw.url, id).await;
    println!();
    println!(
        "| export of a 60 s record ({} samples), median of 5 | ms | first byte ms | bytes | MB/s |",
        rec["sample_count"]
    );
    println!("|---|---|---|---|---|");
    for format in ["mcap", "csv", "json"] {
        let (ms, first, size) = export_time(&c, &gw.url, id, format).await;
        println!("| {format} | {ms:.1} | {first:.1} | {size} | {:.1} |", size as f64 / 1e6 / (ms / 1e3));
    }
    support::stop(gw);
}
