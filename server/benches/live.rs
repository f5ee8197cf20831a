//! Live telemetry figures (issue: live telemetry). Prints a table; no assertions.
//!
//!     cargo bench -p server --bench live -- [--seconds 10] [--min-clients 250] [--max-clients 8000]
//!
//! Starts the real `rig-gateway` binary (release) on loopback ports, with the `sim` rig
//! (paced, SCHED_FIFO 50 if allowed) and a `fast` rig whose realtime jobs run unpaced.
//! * latency tick -> client: a WebSocket client (tokio-tungstenite, full rate, JSON) and a
//!   Zenoh subscriber (peer session connected to the gateway) during a paced experiment;
//!   latency = CLOCK_MONOTONIC at receipt - `mono_ns` of the frame's first sample's tick;
//! * fan-out: N WebSocket clients at 50 Hz decimated plus one at full rate, N doubling until
//!   the p99 latency passes 50 ms, then bisected to 250 clients; the loop's overruns during
//!   each step (from /metrics);
//! * Zenoh throughput: a 60 s experiment on the unpaced rig to one subscriber, samples/s.
//!
//! Every request and WebSocket is authenticated. By default a student submits and watches
//! (each frame passes the per-viewer privacy filter as a non-staff viewer, the costlier
//! path; quotas are off); `--admin-viewers 1` does it all as the admin (and writes no
//! `[quotas]`, so the bench also runs against builds older than the quotas).
#![allow(clippy::print_stdout)]

mod support;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures::{SinkExt, StreamExt};
use serde_json::{json, Value};
use support::*;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::Message;

/// The token the experiments are submitted and watched with.
static TOKEN: std::sync::OnceLock<String> = std::sync::OnceLock::new();
/// An admin's client, for /metrics.
static ADMIN: std::sync::OnceLock<reqwest::Client> = std::sync::OnceLock::new();

/// The WebSocket request with the token.
fn ws_request(url: &str) -> tokio_tungstenite::tungstenite::handshake::client::Request {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut r = url.into_client_request().unwrap();
    r.headers_mut().insert("authorization", format!("Bearer {}", TOKEN.get().unwrap()).parse().unwrap());
    r
}

fn mono_ns() -> u64 {
    rt_core::rt::clock::monotonic_ns()
}

async fn overruns(_: &reqwest::Client, base: &str) -> u64 {
    support::overruns(ADMIN.get().unwrap(), base).await
}

/// What the clients of one step share: how many are subscribed, and the phase
/// (0 = connecting, 1 = recording, 2 = stop).
#[derive(Debug, Default)]
struct Step {
    ready: std::sync::atomic::AtomicUsize,
    phase: std::sync::atomic::AtomicU8,
}

/// A client at `rate_hz` recording (receipt - tick) latencies while the step records.
async fn ws_client(url: String, rate_hz: u32, lat: Arc<Mutex<Vec<u64>>>, step: Arc<Step>) {
    use std::sync::atomic::Ordering::Relaxed;
    // tungstenite zero-fills its whole read buffer (128 KiB by default) before every read;
    // 1 000 clients in this process would spend a core on memset. A browser has no such cost.
    let cfg = WebSocketConfig::default().read_buffer_size(4096);
    let Ok((mut ws, _)) = tokio_tungstenite::connect_async_with_config(ws_request(&url), Some(cfg), false).await else {
        return;
    };
    let sub = json!({"op": "subscribe", "rig": "sim", "rate_hz": rate_hz, "events": false});
    if ws.send(Message::Text(sub.to_string().into())).await.is_err() {
        return;
    }
    let mut mine = Vec::new();
    while step.phase.load(Relaxed) < 2 {
        match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                let now = mono_ns();
                if t.contains("\"type\":\"subscribed\"") {
                    step.ready.fetch_add(1, Relaxed);
                }
                if step.phase.load(Relaxed) != 1 {
                    continue;
                }
                if let Some(i) = t.find("\"mono_ns\":") {
                    let rest = &t[i + 10..];
                    let end = rest.find([',', '}']).unwrap_or(rest.len());
                    if let Ok(m) = rest[..end].parse::<u64>() {
                        if m > 0 {
                            mine.push(now.saturating_sub(m));
                        }
                    }
                }
            }
            Ok(Some(Ok(_))) | Err(_) => {}
            _ => break,
        }
    }
    lat.lock().unwrap().extend(mine);
    let _ = ws.close(None).await;
}

/// One fan-out step: `n` clients at 50 Hz plus one at full rate, during a paced experiment
/// of `secs`. Returns (frames, frames/s, p50, p99, max, overruns) over the experiment.
async fn fan_out(c: &reqwest::Client, base: &str, ws_url: &str, n: u64, secs: u64) -> (usize, f64, f64, f64, f64, u64) {
    let lat = Arc::new(Mutex::new(Vec::new()));
    let full = Arc::new(Mutex::new(Vec::new()));
    let step = Arc::new(Step::default());
    let mut tasks = Vec::new();
    for _ in 0..n {
        tasks.push(tokio::spawn(ws_client(ws_url.to_string(), 50, lat.clone(), step.clone())));
    }
    tasks.push(tokio::spawn(ws_client(ws_url.to_string(), 500, full.clone(), step.clone())));
    let deadline = Instant::now() + Duration::from_secs(60);
    while step.ready.load(std::sync::atomic::Ordering::Relaxed) < n as usize + 1 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let before = overruns(c, base).await;
    let t0 = Instant::now();
    step.phase.store(1, std::sync::atomic::Ordering::Relaxed);
    let id = run_exp(c, base, "sim", secs as f64).await;
    wait_done(c, base, id).await;
    step.phase.store(2, std::sync::atomic::Ordering::Relaxed);
    let dt = t0.elapsed().as_secs_f64();
    let during = overruns(c, base).await - before;
    for t in tasks {
        let _ = t.await;
    }
    let mut v = std::mem::take(&mut *lat.lock().unwrap());
    let mut f = std::mem::take(&mut *full.lock().unwrap());
    v.append(&mut f);
    let frames = v.len();
    (frames, frames as f64 / dt, pct(&mut v, 0.5), pct(&mut v, 0.99), pct(&mut v, 1.0), during)
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let secs = arg("--seconds", 10);
    let max_clients = arg("--max-clients", 8000);
    let zport = free_port();
    let admin_viewers = arg("--admin-viewers", 0) == 1;
    let mut toml = "[[rigs]]\nid = \"sim\"\n[[rigs]]\nid = \"fast\"\npacing = \"unpaced\"\n".to_string();
    if !admin_viewers {
        toml.push_str("[quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n");
    }
    let gw = support::start("live", &toml, &["--zenoh-listen", &format!("tcp/127.0.0.1:{zport}")]);
    let base = gw.url.clone();
    let ws_url = gw.ws_url();
    let cli = |args: &[&str]| gw.cli(args);
    let admin_token = gw.token.clone();
    ADMIN.set(client_with(&admin_token)).unwrap();
    let token = if admin_viewers {
        admin_token
    } else {
        cli(&["user", "add", "ada", "--role", "student"]);
        cli(&["token", "create", "--user", "ada"])
    };
    TOKEN.set(token.clone()).unwrap();
    let c = client_with(&token);
    println!("# viewers and submitter: {}", if admin_viewers { "admin" } else { "a student (ada)" });
    println!("# live telemetry benchmarks (gateway pid {}, release)", gw.pid());
    println!();

    // Latency: one WebSocket client and one Zenoh subscriber during a paced experiment.
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"peer\"").unwrap();
    zc.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{zport}\"]")).unwrap();
    zc.insert_json5("listen/endpoints", "[]").unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false").unwrap();
    let z = zenoh::open(zc).await.unwrap();
    let zlat = Arc::new(Mutex::new(Vec::new()));
    let zl = zlat.clone();
    let zsamples = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let zs = zsamples.clone();
    let zspan = Arc::new(Mutex::new((u64::MAX, 0u64)));
    let zspan2 = zspan.clone();
    let _sub = z
        .declare_subscriber("lab/rigs/*/telemetry")
        .callback(move |s| {
            let zspan = &zspan2;
            let now = mono_ns();
            let b = s.payload().to_bytes();
            if s.key_expr().as_str() == "lab/rigs/sim/telemetry" {
                if let Ok(v) = serde_json::from_slice::<Value>(&b) {
                    zl.lock().unwrap().push(now.saturating_sub(v["mono_ns"].as_u64().unwrap_or(now)));
                }
            } else {
                // Count the experiment's samples without parsing (a cheap subscriber): every
                // sample has `"experiment":` followed by its id, or null for idle ticks.
                let text = String::from_utf8_lossy(&b);
                let n = text.matches("\"experiment\":").count() - text.matches("\"experiment\":null").count();
                if n > 0 {
                    zs.fetch_add(n as u64, std::sync::atomic::Ordering::Relaxed);
                    let mut span = zspan.lock().unwrap();
                    span.0 = span.0.min(now);
                    span.1 = span.1.max(now);
                }
            }
        })
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(1)).await;
    zlat.lock().unwrap().clear();
    let wlat = Arc::new(Mutex::new(Vec::new()));
    let step = Arc::new(Step::default());
    let t = tokio::spawn(ws_client(ws_url.clone(), 500, wlat.clone(), step.clone()));
    let deadline = Instant::now() + Duration::from_secs(10);
    while step.ready.load(std::sync::atomic::Ordering::Relaxed) < 1 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    step.phase.store(1, std::sync::atomic::Ordering::Relaxed);
    zlat.lock().unwrap().clear();
    let id = run_exp(&c, &base, "sim", secs as f64).await;
    wait_done(&c, &base, id).await;
    step.phase.store(2, std::sync::atomic::Ordering::Relaxed);
    t.await.unwrap();
    let mut w = std::mem::take(&mut *wlat.lock().unwrap());
    let mut zv = std::mem::take(&mut *zlat.lock().unwrap());
    println!("| latency tick -> client ({secs} s paced experiment) | frames | p50 ms | p99 ms | max ms | target p99 |");
    println!("|---|---|---|---|---|---|");
    let (wn, zn) = (w.len(), zv.len());
    println!(
        "| WebSocket, full rate, JSON | {wn} | {:.3} | {:.3} | {:.3} | <= 5 ms |",
        pct(&mut w, 0.5),
        pct(&mut w, 0.99),
        pct(&mut w, 1.0)
    );
    println!(
        "| Zenoh subscriber (peer) | {zn} | {:.3} | {:.3} | {:.3} | <= 2 ms |",
        pct(&mut zv, 0.5),
        pct(&mut zv, 0.99),
        pct(&mut zv, 1.0)
    );

    // Fan-out.
    println!();
    println!("| fan-out: clients at 50 Hz + 1 at 500 Hz | frames | p50 ms | p99 ms | max ms | loop overruns during the run |");
    println!("|---|---|---|---|---|---|");
    // Double N until p99 passes 50 ms, then bisect down to a step of 250 clients.
    let row = |n: u64, r: (usize, f64, f64, f64, f64, u64)| {
        println!("| {n} + 1 | {} ({:.0}/s) | {:.3} | {:.3} | {:.3} | {} |", r.0, r.1, r.2, r.3, r.4, r.5);
        r.3 <= 50.0
    };
    // Baseline: the full-rate client alone, for the loop's overruns on this machine.
    row(0, fan_out(&c, &base, &ws_url, 0, secs).await);
    let (cr, br, wr, rr) = (&c, &base, &ws_url, &row);
    let probe = move |n| async move { rr(n, fan_out(cr, br, wr, n, secs).await) };
    let (pass, fail) = largest_passing(arg("--min-clients", 250), max_clients, 250, probe).await;
    println!();
    match fail {
        Some(f) => println!("Largest N with p99 <= 50 ms: **{pass} + 1** ({f} + 1 failed)."),
        None => println!("Largest N with p99 <= 50 ms: **>= {pass} + 1** (stopped at --max-clients {max_clients})."),
    }

    // Zenoh throughput, unpaced.
    zsamples.store(0, std::sync::atomic::Ordering::Relaxed);
    *zspan.lock().unwrap() = (u64::MAX, 0);
    let t0 = Instant::now();
    let id = run_exp(&c, &base, "fast", 60.0).await;
    wait_done(&c, &base, id).await;
    let deadline = Instant::now() + Duration::from_secs(5);
    while zsamples.load(std::sync::atomic::Ordering::Relaxed) < 30_000 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let total = t0.elapsed().as_secs_f64();
    let got = zsamples.load(std::sync::atomic::Ordering::Relaxed);
    let rec: Value = c.get(format!("{base}/api/v1/experiments/{id}")).send().await.unwrap().json().await.unwrap();
    let m = ADMIN.get().unwrap().get(format!("{base}/metrics")).send().await.unwrap().text().await.unwrap();
    let counter =
        |name: &str| m.lines().find(|l| l.starts_with(name)).and_then(|l| l.rsplit(' ').next()).unwrap_or("?");
    let (first, last) = *zspan.lock().unwrap();
    let dt = (last.saturating_sub(first)) as f64 * 1e-9;
    println!();
    println!(
        "Zenoh throughput, one subscriber, 60 s experiment (30 000 samples) on the unpaced rig: {got} samples received, \
         first to last in {:.1} ms = **{:.0} samples/s** ({:.0}x the 500 Hz rate; target >= 100x); submit to the last \
         sample received (or 5 s after the end) {:.0} ms; stored {} samples; gateway drops: feed {}, hub {}",
        dt * 1e3,
        got as f64 / dt.max(1e-9),
        got as f64 / dt.max(1e-9) / 500.0,
        total * 1e3,
        rec["sample_count"],
        counter("rig_gateway_zenoh_dropped_total "),
        counter("rig_gateway_live_batches_dropped_total "),
    );
    support::stop(gw);
    let _ = z.close().await;
}
