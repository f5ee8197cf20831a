//! Live telemetry over WebSocket with a real client (tokio-tungstenite), and over Zenoh with
//! a real Zenoh session acting as the router a lab would run.

use std::time::{Duration, Instant};

use crate::common::*;
use futures::{SinkExt, StreamExt};
use serde_json::{json, Value};
use server::{decode_binary, BinaryFrame};
use tokio_tungstenite::tungstenite::Message;

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn subscribe(gw: &Gateway, msg: Value) -> Ws {
    let (ws, _) = tokio_tungstenite::connect_async(gw.ws_request()).await.expect("ws connect");
    handshake(ws, msg).await
}

/// A client with a tiny receive buffer, so that not reading stalls it quickly.
async fn subscribe_small_buffer(gw: &Gateway, msg: Value) -> Ws {
    let url = gw.ws_url();
    let addr: std::net::SocketAddr = url.trim_start_matches("ws://").split('/').next().unwrap().parse().unwrap();
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let stream = sock.connect(addr).await.unwrap();
    let (ws, _) = tokio_tungstenite::client_async(gw.ws_request(), tokio_tungstenite::MaybeTlsStream::Plain(stream))
        .await
        .unwrap();
    handshake(ws, msg).await
}

async fn handshake(mut ws: Ws, msg: Value) -> Ws {
    ws.send(Message::Text(msg.to_string().into())).await.unwrap();
    loop {
        let m = ws.next().await.unwrap().unwrap();
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "subscribed" {
                return ws;
            }
            assert_ne!(v["type"], "error", "{v}");
        }
    }
}

#[derive(Default)]
struct Seen {
    samples: Vec<Value>,
    windows: Vec<(u64, u32, [f64; 7], [f64; 7])>,
    finished: Option<Value>,
    lag: u64,
}

/// Reads until experiment `id` has finished (bounded), keeping what belongs to it.
async fn collect(ws: &mut Ws, id: i64, secs: u64) -> Seen {
    let mut seen = Seen::default();
    let deadline = Instant::now() + Duration::from_secs(secs);
    while seen.finished.is_none() {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "experiment {id} not finished on the stream within {secs} s");
        let Ok(Some(Ok(m))) = tokio::time::timeout(left, ws.next()).await else { panic!("stream ended") };
        match m {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                match v["type"].as_str().unwrap() {
                    "samples" => {
                        assert_eq!(v["v"], 1);
                        for s in v["samples"].as_array().into_iter().flatten() {
                            if s["experiment"] == id {
                                seen.samples.push(s.clone());
                            }
                        }
                    }
                    "event" if v["event"] == "finished" && v["experiment"] == id => seen.finished = Some(v),
                    "lag" => seen.lag += v["dropped_frames"].as_u64().unwrap_or(0),
                    _ => {}
                }
            }
            Message::Binary(b) => match decode_binary(&b).expect("a valid binary frame") {
                BinaryFrame::Decimated { windows, .. } => {
                    for w in windows.iter().filter(|w| w.experiment == id as u64) {
                        seen.windows.push((w.tick, w.n, w.min, w.max));
                    }
                }
                BinaryFrame::Full { .. } => {}
            },
            _ => {}
        }
    }
    seen
}

#[tokio::test(flavor = "multi_thread")]
async fn websocket_full_rate_is_complete_and_decimated_keeps_the_envelope() {
    let dir = temp_dir("ws");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let c = gw.client();
    let mut full = subscribe(&gw, json!({"op": "subscribe", "rig": "sim", "rate_hz": 500})).await;
    let mut dec = subscribe(&gw, json!({"op": "subscribe", "rig": "sim", "rate_hz": 50, "format": "binary"})).await;
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 2})).await;
    let (a, b) = tokio::join!(collect(&mut full, id, 60), collect(&mut dec, id, 60));
    // Every sample, in order, identical to the stored record.
    let seqs: Vec<u64> = a.samples.iter().map(|s| s["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, (0..1000).collect::<Vec<_>>());
    assert_eq!(a.lag, 0);
    assert_eq!(a.finished.as_ref().unwrap()["status"], "succeeded");
    assert!(a.finished.as_ref().unwrap()["detail"]["metrics"]["residual_vibration_rms_rad"].is_number());
    let text = c.get(format!("{}/api/v1/experiments/{id}/samples", gw.url)).send().await.unwrap().text().await.unwrap();
    let (_, _, rows) = parse_csv(&text);
    for (s, r) in a.samples.iter().zip(&rows) {
        assert_eq!(s["theta_m"].as_f64().unwrap().to_bits(), r[4].parse::<f64>().unwrap().to_bits());
        assert_eq!(s["gamma_c"].as_f64().unwrap().to_bits(), r[7].parse::<f64>().unwrap().to_bits());
    }
    // The 50 Hz min/max windows are exactly the envelope of the full stream.
    assert!(b.windows.len() >= 95, "{} windows", b.windows.len());
    let signal = |s: &Value, i: usize| {
        let k = ["theta_t_ref", "theta_m_ref", "theta_m", "theta_t", "theta_t_est", "gamma_c", "voltage"][i];
        s[k].as_f64().unwrap()
    };
    let mut checked = 0;
    for (tick, n, min, max) in &b.windows {
        let inside: Vec<&Value> = a
            .samples
            .iter()
            .filter(|s| (*tick..*tick + u64::from(*n)).contains(&s["tick"].as_u64().unwrap()))
            .collect();
        if inside.len() != *n as usize {
            continue; // a window straddling the start or the end of the experiment
        }
        for i in 0..7 {
            let lo = inside.iter().map(|s| signal(s, i)).fold(f64::INFINITY, f64::min);
            let hi = inside.iter().map(|s| signal(s, i)).fold(f64::NEG_INFINITY, f64::max);
            assert_eq!((min[i], max[i]), (lo, hi), "window at tick {tick}, signal {i}");
        }
        checked += 1;
    }
    assert!(checked >= 95, "{checked} windows checked");
    // A bad subscription is answered, not dropped.
    let (mut ws, _) = tokio_tungstenite::connect_async(gw.ws_request()).await.unwrap();
    ws.send(Message::Text(json!({"op": "subscribe", "rig": "sim", "rate_hz": 7}).to_string().into())).await.unwrap();
    let Some(Ok(Message::Text(t))) = ws.next().await else { panic!() };
    let v: Value = serde_json::from_str(&t).unwrap();
    assert_eq!((v["type"].as_str(), v["field"].as_str()), (Some("error"), Some("rate_hz")));
    // Keep-alive: a ping is answered; a close is answered with a close.
    ws.send(Message::Ping(b"still there?".to_vec().into())).await.unwrap();
    let Some(Ok(Message::Pong(p))) = tokio::time::timeout(Duration::from_secs(10), ws.next()).await.unwrap() else {
        panic!("no pong")
    };
    assert_eq!(&p[..], b"still there?");
    ws.send(Message::Close(None)).await.unwrap();
    let mut closed = false;
    while let Some(m) = tokio::time::timeout(Duration::from_secs(10), ws.next()).await.unwrap() {
        closed |= matches!(m, Ok(Message::Close(_)));
    }
    assert!(closed, "the gateway answers a close");
    // A client message over 64 KiB ends the connection (the gateway does not buffer it).
    let (mut ws, _) = tokio_tungstenite::connect_async(gw.ws_request()).await.unwrap();
    let _ = ws.send(Message::Text("x".repeat(100 * 1024).into())).await;
    let mut ended = false;
    while !ended {
        match tokio::time::timeout(Duration::from_secs(10), ws.next()).await.expect("the gateway closes it") {
            None | Some(Err(_)) | Some(Ok(Message::Close(_))) => ended = true,
            Some(Ok(m)) => panic!("unexpected {m:?}"),
        }
    }
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn two_hundred_clients_ten_stalled_readers_still_get_everything() {
    let dir = temp_dir("fanout");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let c = gw.client();
    // 10 clients that subscribe at full rate and then never read.
    let mut stalled: Vec<Ws> = Vec::new();
    for _ in 0..10 {
        stalled.push(subscribe_small_buffer(&gw, json!({"op": "subscribe", "rig": "sim", "rate_hz": 500})).await);
    }
    // 190 readers: 180 at 50 Hz, 10 at full rate.
    let mut readers = Vec::new();
    for k in 0..190 {
        let rate = if k < 10 { 500 } else { 50 };
        readers
            .push(subscribe(&gw, json!({"op": "subscribe", "rig": "sim", "rate_hz": rate, "format": "binary"})).await);
    }
    let rss0 = rss_kb(gw.pid());
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 8})).await;
    let tasks: Vec<_> =
        readers.into_iter().map(|mut ws| tokio::spawn(async move { collect(&mut ws, id, 90).await })).collect();
    let mut full_rate_samples = Vec::new();
    for (k, t) in tasks.into_iter().enumerate() {
        let seen = t.await.unwrap();
        assert_eq!(seen.finished.as_ref().unwrap()["status"], "succeeded");
        if k >= 10 {
            assert!(seen.windows.len() >= 390, "reader {k}: {} windows", seen.windows.len());
        } else {
            full_rate_samples.push(seen.lag);
        }
    }
    let rss1 = rss_kb(gw.pid());
    assert!(rss1 < rss0 + 200 * 1024, "memory stays bounded: {rss0} kB -> {rss1} kB");
    // A stalled client that resumes reading is told what it lost (drop-oldest), then goes on.
    for ws in stalled.iter_mut() {
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut lost = 0;
        while lost == 0 {
            assert!(Instant::now() < deadline, "no lag notice for a stalled client");
            if let Some(Ok(Message::Text(t))) = tokio::time::timeout(Duration::from_secs(5), ws.next()).await.unwrap() {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "lag" {
                    lost = v["dropped_frames"].as_u64().unwrap();
                }
            }
        }
        assert!(lost > 100, "lost {lost} frames");
    }
    // The stored record is complete, and the stalled clients cost counted drops, nothing else.
    let (_, v) = get(&c, &format!("{}/api/v1/experiments/{id}", gw.url)).await;
    assert_eq!(v["sample_count"], 4000);
    let m = c.get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
    let val = |name: &str| -> f64 {
        m.lines().find(|l| l.starts_with(name)).and_then(|l| l.rsplit(' ').next()?.parse().ok()).unwrap_or(-1.0)
    };
    // The readers have closed their connections; the stalled ones are still open.
    assert_eq!(val("rig_gateway_ws_clients "), 10.0, "{m}");
    assert!(val("rig_gateway_ws_frames_dropped_total ") > 0.0, "stalled clients lose frames: {m}");
    assert_eq!(val("rig_gateway_live_batches_dropped_total "), 0.0);
    assert!(m.contains("rig_gateway_loop_wake_latency_seconds_bucket{rig=\"sim\",le=\"+Inf\"}"), "{m}");
    assert!(m.contains("rig_gateway_jobs{status=\"succeeded\"} 1"));
    assert!(m.contains("rig_gateway_build_info{version="), "{m}");
    drop(stalled);
    gw.stop();
}

/// A peer session connecting to the gateway's listener only (no scouting, no listener).
fn peer_of(endpoint: &str) -> zenoh::Config {
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"peer\"").unwrap();
    zc.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).unwrap();
    zc.insert_json5("listen/endpoints", "[]").unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false").unwrap();
    zc
}

fn router(port: u16) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"router\"").unwrap();
    c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c
}

#[tokio::test(flavor = "multi_thread")]
async fn zenoh_liveliness_telemetry_and_queryable_through_a_router() {
    let port = free_port();
    let session = zenoh::open(router(port)).await.unwrap();
    let alive = session.liveliness().declare_subscriber("lab/rigs/*/alive").await.unwrap();
    let telemetry = session.declare_subscriber("lab/rigs/sim/telemetry").await.unwrap();
    let dir = temp_dir("zenoh");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let gw = Gateway::start_with(&dir, &["--zenoh-connect", &endpoint]);
    let appear = tokio::time::timeout(Duration::from_secs(20), alive.recv_async()).await.expect("rig appears").unwrap();
    assert_eq!(appear.key_expr().as_str(), "lab/rigs/sim/alive");
    assert_eq!(appear.kind(), zenoh::sample::SampleKind::Put);

    let c = gw.client();
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 1})).await;
    let mut seqs = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while seqs.last() != Some(&499) && Instant::now() < deadline {
        let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(5), telemetry.recv_async()).await else { continue };
        let f: Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
        assert_eq!(f["v"], 1);
        seqs.extend(
            f["samples"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|x| x["experiment"] == id)
                .map(|x| x["seq"].as_u64().unwrap()),
        );
    }
    // Telemetry is a live, lossy path (congestion control Drop): samples arrive in order, and
    // Zenoh drops one only when its transmit queue is full, which on loopback takes a
    // subscriber stalled for longer than the queue holds. So nearly all arrive: more than
    // 95 %, which a gateway losing one batch in twenty would fail (half, the old bound, would
    // not).
    // The stored record is complete (checked below).
    assert!(seqs.len() > 475, "{} of 500 samples live over Zenoh", seqs.len());
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "in order");
    wait_done(&c, &gw.url, id).await;
    // The stored records need a capability for that record (POST /api/v1/zenoh/capabilities,
    // the HTTP rule: a student gets none for another's record); an API token in a selector,
    // a forged capability or one for another record are refused.
    user_add(&dir, "ada", "student");
    let student = client_with(&token_for(&dir, "ada"));
    let caps = format!("{}/api/v1/zenoh/capabilities", gw.url);
    assert_eq!(post(&student, &caps, &json!({"experiment": id})).await.0, 403, "another's record");
    let (s, cap) = post(&c, &caps, &json!({"experiment": id})).await;
    assert_eq!(s, 201, "{cap}");
    let t = cap["capability"].as_str().unwrap().to_string();
    let reply_key = hex::decode(cap["reply_key"].as_str().unwrap()).unwrap();
    assert_eq!(cap["record_selector"], format!("lab/rigs/sim/experiments/{id}?cap={t}"));
    // The signature covers the selector asked and the payload.
    let signed = |r: &zenoh::query::Reply, selector: &str| {
        use hmac::Mac;
        let s = r.result().unwrap();
        let got = s.attachment().map(|a| a.to_bytes().to_vec()).unwrap_or_default();
        let mut m = hmac::Hmac::<sha2::Sha256>::new_from_slice(&reply_key).unwrap();
        m.update(selector.as_bytes());
        m.update(b"\n");
        m.update(&s.payload().to_bytes());
        got == hex::encode(m.finalize().into_bytes()).into_bytes()
    };
    for (sel, want) in [
        (format!("lab/rigs/sim/experiments/{id}"), Some("capability")),
        (format!("lab/rigs/sim/experiments/{id}/samples"), Some("capability")),
        (format!("lab/rigs/sim/experiments/{id}?token={}", gw.token), Some("token")),
        (format!("lab/rigs/sim/experiments/{id}?cap=c1.1.{id}.sim.99999999999999.00"), Some("cap")),
        (format!("lab/rigs/sim/experiments/{}?cap={t}", id + 1), Some("cap")),
    ] {
        let replies: Vec<_> = {
            let rx = session.get(sel.as_str()).timeout(Duration::from_secs(10)).await.unwrap();
            let mut v = Vec::new();
            while let Ok(r) = rx.recv_async().await {
                v.push(r);
            }
            v
        };
        assert!(replies.iter().all(|r| r.result().is_err()), "{sel}: no record served");
        match want {
            Some(w) => {
                let e = replies[0].result().unwrap_err().payload().try_to_string().unwrap().to_string();
                assert!(e.contains(w), "{sel}: {e}");
            }
            None => assert!(replies.is_empty(), "{sel}: another user's record is answered like none"),
        }
    }
    let record = format!("lab/rigs/sim/experiments/{id}?cap={t}");
    let replies = session.get(record.as_str()).await.unwrap();
    let r = tokio::time::timeout(Duration::from_secs(10), replies.recv_async()).await.unwrap().unwrap();
    assert!(signed(&r, &record), "the gateway's answer carries its signature");
    assert!(!signed(&r, &format!("{record};offset=0")), "it does not pass for another query's");
    let rec: Value = serde_json::from_slice(&r.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(rec["status"], "succeeded");
    assert_eq!(rec["sample_count"], 500);
    let replies = session.get(format!("lab/rigs/sim/experiments/{id}/samples?cap={t}")).await.unwrap();
    let r = tokio::time::timeout(Duration::from_secs(10), replies.recv_async()).await.unwrap().unwrap();
    let all: Value = serde_json::from_slice(&r.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(all["samples"].as_array().unwrap().len(), 500);
    assert_eq!((all["total"].as_u64(), all["next_offset"].as_u64()), (Some(500), None));
    // A page: selector parameters offset and limit.
    let replies =
        session.get(format!("lab/rigs/sim/experiments/{id}/samples?cap={t};offset=120;limit=50")).await.unwrap();
    let r = tokio::time::timeout(Duration::from_secs(10), replies.recv_async()).await.unwrap().unwrap();
    let page: Value = serde_json::from_slice(&r.result().unwrap().payload().to_bytes()).unwrap();
    let seqs: Vec<u64> = page["samples"].as_array().unwrap().iter().map(|s| s["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, (120..170).collect::<Vec<_>>());
    assert_eq!(page["samples"][0], all["samples"][120]);
    assert_eq!((page["offset"].as_u64(), page["next_offset"].as_u64()), (Some(120), Some(170)));
    let replies = session.get(format!("lab/rigs/sim/experiments/{id}/samples?cap={t};limit=x")).await.unwrap();
    let r = tokio::time::timeout(Duration::from_secs(10), replies.recv_async()).await.unwrap().unwrap();
    let err = r.result().unwrap_err().payload().try_to_string().unwrap().to_string();
    assert!(err.starts_with("limit: must be an integer in [1, "), "{err}");
    // A long record comes a page at a time: without `limit` (or with a larger one) a reply
    // holds at most 10 000 samples, and `next_offset` leads through the rest.
    let long = submit(&c, &gw.url, &json!({"rig": "sim", "duration_s": 30})).await;
    wait_done(&c, &gw.url, long).await;
    let (s, cap) = post(&c, &caps, &json!({"experiment": long})).await;
    assert_eq!(s, 201, "{cap}");
    let sel = cap["samples_selector"].as_str().unwrap().to_string();
    let mut seqs = Vec::new();
    let mut offset = Some(0);
    let mut pages = 0;
    while let Some(o) = offset {
        let ask = if pages == 0 { sel.clone() } else { format!("{sel};offset={o};limit=500000") };
        let replies = session.get(ask.as_str()).await.unwrap();
        let r = tokio::time::timeout(Duration::from_secs(10), replies.recv_async()).await.unwrap().unwrap();
        let page: Value = serde_json::from_slice(&r.result().unwrap().payload().to_bytes()).unwrap();
        let n = page["samples"].as_array().unwrap().len();
        assert!(n <= 10_000, "{n} samples in one reply");
        seqs.extend(page["samples"].as_array().unwrap().iter().map(|s| s["seq"].as_u64().unwrap()));
        assert_eq!(page["total"], 15_000);
        offset = page["next_offset"].as_u64();
        pages += 1;
    }
    assert_eq!((pages, seqs), (2, (0..15_000).collect::<Vec<_>>()), "two pages, every sample once");

    assert!(gw.stop().success());
    let gone =
        tokio::time::timeout(Duration::from_secs(20), alive.recv_async()).await.expect("rig disappears").unwrap();
    assert_eq!(gone.kind(), zenoh::sample::SampleKind::Delete);
    assert_eq!(gone.key_expr().as_str(), "lab/rigs/sim/alive");
    session.close().await.unwrap();
}

/// Counts the experiment samples in a telemetry payload without parsing it (every sample has
/// `"experiment":` followed by its id, or null for an idle tick).
fn experiment_samples(text: &str) -> (u64, u64) {
    let all = text.matches("\"experiment\":").count() as u64;
    let idle = text.matches("\"experiment\":null").count() as u64;
    (all - idle, idle)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_stalled_zenoh_peer_costs_dropped_telemetry_nothing_else() {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::SeqCst};
    use std::sync::{Arc, Mutex};
    let port = free_port();
    let dir = temp_dir("zenoh-stall");
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, "[[rigs]]\nid = \"sim\"\n[[rigs]]\nid = \"fast\"\npacing = \"unpaced\"\n").unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", &endpoint, "--config", cfg.to_str().unwrap()]);

    // A peer whose subscriber stops reading at its first message: its transport stops
    // reading the socket, so the gateway's queue towards it fills.
    let peer = zenoh::open(peer_of(&endpoint)).await.unwrap();
    let (release, released) = std::sync::mpsc::channel::<()>();
    let released = Mutex::new(Some(released));
    let stalled = Arc::new(AtomicBool::new(false));
    let (got, idle_after) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    let (st, g, ia) = (stalled.clone(), got.clone(), idle_after.clone());
    let _sub = peer
        .declare_subscriber("lab/rigs/fast/telemetry")
        .callback(move |s| {
            if let Some(rx) = released.lock().unwrap().take() {
                st.store(true, SeqCst);
                let _ = rx.recv_timeout(Duration::from_secs(300));
            }
            let (n, idle) = experiment_samples(&String::from_utf8_lossy(&s.payload().to_bytes()));
            // A message of idle ticks only, after experiment samples: the burst has passed.
            if n == 0 && g.load(SeqCst) > 0 {
                ia.fetch_add(idle, SeqCst);
            }
            g.fetch_add(n, SeqCst);
        })
        .await
        .unwrap();
    poll("the peer to stall", 30, || {
        let s = stalled.load(SeqCst);
        async move { s.then_some(()) }
    })
    .await;

    // ~100 MB of telemetry towards the stalled peer: a 600 s experiment on the unpaced rig.
    let c = gw.client();
    let burst = submit(&c, &gw.url, &json!({"rig": "fast", "pacing": "realtime", "duration_s": 600})).await;
    let v = wait_done(&c, &gw.url, burst).await;
    assert_eq!(v["status"], "succeeded", "{v}");
    assert_eq!(v["sample_count"], 300_000, "the stored record is complete");

    // Meanwhile a WebSocket viewer of the paced rig misses nothing.
    let mut ws = subscribe(&gw, json!({"op": "subscribe", "rig": "sim", "rate_hz": 500})).await;
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 2})).await;
    let seen = collect(&mut ws, id, 60).await;
    let seqs: Vec<u64> = seen.samples.iter().map(|s| s["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, (0..1000).collect::<Vec<_>>());
    assert_eq!(seen.lag, 0);
    let (_, v) = get(&c, &format!("{}/api/v1/experiments/{id}", gw.url)).await;
    assert_eq!(v["sample_count"], 1000);

    // Released, the peer gets what its queues held, then the live idle stream again: the
    // gateway dropped the rest (congestion control Drop) instead of blocking or buffering it.
    release.send(()).unwrap();
    poll("live telemetry after the burst", 120, || {
        let n = idle_after.load(SeqCst);
        async move { (n > 0).then_some(()) }
    })
    .await;
    let n = got.load(SeqCst);
    assert!(n < 300_000, "the stalled peer got {n} of 300000 samples: nothing was dropped");
    let m = c.get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
    assert!(m.contains("rig_gateway_live_batches_dropped_total 0"), "the drain never waited: {m}");
    peer.close().await.unwrap();
    assert!(gw.stop().success());
}

/// Paced ticks reach Zenoh from the hub directly, bursts through a pacing task: across the switch from one path to the other (idle -> burst -> idle on the unpaced
/// rig) the subscriber still sees every message in tick order.
#[tokio::test(flavor = "multi_thread")]
async fn zenoh_telemetry_stays_in_tick_order_across_a_burst() {
    use std::sync::{Arc, Mutex};
    let port = free_port();
    let dir = temp_dir("zenoh-order");
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, "[[rigs]]\nid = \"fast\"\npacing = \"unpaced\"\n").unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", &endpoint, "--config", cfg.to_str().unwrap()]);
    let peer = zenoh::open(peer_of(&endpoint)).await.unwrap();
    /// The ticks of one message, and how many of its samples belong to the experiment.
    type Message = (Vec<u64>, usize);
    // The callback only keeps the bytes (parsed afterwards): a subscriber that parsed 60 000
    // samples of JSON as they came would itself be the slow reader that makes Zenoh drop.
    let seen: Arc<Mutex<Vec<Vec<u8>>>> = Arc::default();
    let s2 = seen.clone();
    let _sub = peer
        .declare_subscriber("lab/rigs/fast/telemetry")
        .callback(move |s| s2.lock().unwrap().push(s.payload().to_bytes().into_owned()))
        .await
        .unwrap();
    let parse = |b: &[u8]| -> Message {
        let f: Value = serde_json::from_slice(b).unwrap();
        let samples = f["samples"].as_array().unwrap();
        let ticks = samples.iter().map(|x| x["tick"].as_u64().unwrap()).collect();
        (ticks, samples.iter().filter(|x| !x["experiment"].is_null()).count())
    };
    poll("idle telemetry before the burst", 30, || {
        let n = seen.lock().unwrap().len();
        async move { (n > 0).then_some(()) }
    })
    .await;
    let c = gw.client();
    let id = submit(&c, &gw.url, &json!({"rig": "fast", "pacing": "realtime", "duration_s": 120})).await;
    let v = wait_done(&c, &gw.url, id).await;
    assert_eq!((v["status"].as_str(), v["sample_count"].as_u64()), (Some("succeeded"), Some(60_000)), "{v}");
    // Wait for idle ticks after the experiment's samples: messages come in tick order, so an
    // idle message last, after the run ended, comes after all of the run's.
    let ended_at = seen.lock().unwrap().len();
    poll("idle telemetry after the burst", 60, || {
        let m = seen.lock().unwrap();
        let after = m.len() > ended_at && m.last().is_some_and(|b| parse(b).1 == 0);
        async move { after.then_some(()) }
    })
    .await;
    let msgs: Vec<Message> = std::mem::take(&mut *seen.lock().unwrap()).iter().map(|b| parse(b)).collect();
    let ticks: Vec<u64> = msgs.iter().flat_map(|(t, _)| t.iter().copied()).collect();
    assert!(ticks.windows(2).all(|w| w[0] < w[1]), "telemetry out of tick order");
    assert!(msgs.iter().any(|(t, _)| t.len() > 64), "no message took the burst path");
    assert!(msgs.iter().any(|(t, _)| t.len() <= 2), "no message took the direct path");
    // The burst path paces its messages so that Zenoh's queue does not overflow for a reader
    // that keeps up: of the run's 60 000 samples nearly all arrive (95 %, the bound of the
    // paced path; a burst path that lost whole batches, or the tail after the switch back,
    // would fall short). A subscriber that parsed as it read lost 5-30 % of them under load,
    // silently (Zenoh's congestion control Drop; the gateway's own counter stays 0).
    let got: usize = msgs.iter().map(|(_, n)| n).sum();
    let m = c.get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
    let dropped = metric(&m, "rig_gateway_zenoh_dropped_total");
    let published = metric(&m, "rig_gateway_zenoh_publications_total");
    eprintln!(
        "burst: {got} of 60 000 experiment samples over Zenoh; gateway: {published:?} published, {dropped:?} dropped"
    );
    assert_eq!(dropped, Some(0.0), "the gateway dropped messages of its own: {m}");
    assert!(got > 57_000, "{got} of 60 000 experiment samples over Zenoh");
    peer.close().await.unwrap();
    assert!(gw.stop().success());
}

fn metric(m: &str, name: &str) -> Option<f64> {
    m.lines().find(|l| l.starts_with(&format!("{name} "))).and_then(|l| l.rsplit(' ').next()?.parse().ok())
}

async fn zenoh_gauges(c: &reqwest::Client, url: &str) -> (f64, f64) {
    let m = c.get(format!("{url}/metrics")).send().await.unwrap().text().await.unwrap();
    (metric(&m, "rig_gateway_zenoh_session").unwrap(), metric(&m, "rig_gateway_zenoh_routers").unwrap())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_gateway_started_before_its_router_joins_it_and_rejoins_after_a_restart() {
    let port = free_port();
    let dir = temp_dir("zenoh-late-router");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // No router yet: the rig and the HTTP API work all the same.
    let gw = Gateway::start_with(&dir, &["--zenoh-connect", &endpoint]);
    let c = gw.client();
    assert_eq!(zenoh_gauges(&c, &gw.url).await, (0.0, 0.0));
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "duration_s": 0.5})).await;
    assert_eq!(wait_done(&c, &gw.url, id).await["status"], "succeeded");

    for round in 0..2 {
        // The router comes up (the second time: restarts on the same port).
        let router_session = zenoh::open(router(port)).await.unwrap();
        let alive = router_session.liveliness().declare_subscriber("lab/rigs/sim/alive").history(true).await.unwrap();
        let telemetry = router_session.declare_subscriber("lab/rigs/sim/telemetry").await.unwrap();
        let a = tokio::time::timeout(Duration::from_secs(30), alive.recv_async()).await.expect("rig appears").unwrap();
        assert_eq!(a.kind(), zenoh::sample::SampleKind::Put, "round {round}");
        let s =
            tokio::time::timeout(Duration::from_secs(30), telemetry.recv_async()).await.expect("telemetry").unwrap();
        let f: Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
        assert_eq!((f["type"].as_str(), f["rig"].as_str()), (Some("samples"), Some("sim")));
        let url = gw.url.clone();
        poll("the router counted in /metrics", 30, || {
            let (c, url) = (c.clone(), url.clone());
            async move { (zenoh_gauges(&c, &url).await == (1.0, 1.0)).then_some(()) }
        })
        .await;
        router_session.close().await.unwrap();
        // The router went away: the session stays, with no router until it is back.
        poll("the router gone from /metrics", 30, || {
            let (c, url) = (c.clone(), url.clone());
            async move { (zenoh_gauges(&c, &url).await == (1.0, 0.0)).then_some(()) }
        })
        .await;
    }
    assert!(gw.stop().success());
}

/// (doorbell rings, loop ticks) of the `sim` rig, from `/metrics`.
async fn rings_and_ticks(c: &reqwest::Client, url: &str) -> (f64, f64) {
    let m = c.get(format!("{url}/metrics")).send().await.unwrap().text().await.unwrap();
    let rings = metric(&m, "rig_gateway_loop_doorbell_rings_total{rig=\"sim\"}").expect("the rings series");
    (rings, metric(&m, "rig_gateway_loop_ticks_total{rig=\"sim\"}").expect("the ticks series"))
}

/// Rings per tick over the next `ticks` ticks (polled, bounded).
async fn rings_per_tick(c: &reqwest::Client, url: &str, ticks: f64) -> f64 {
    let (r0, t0) = rings_and_ticks(c, url).await;
    let (r1, t1) = poll("the loop ticks on", 30, || async {
        let (r, t) = rings_and_ticks(c, url).await;
        (t - t0 >= ticks).then_some((r, t))
    })
    .await;
    (r1 - r0) / (t1 - t0)
}

/// An idle rig nobody watches lets its drain sleep: its loop rings about once in 10 ticks.
/// A WebSocket viewer, or a Zenoh subscriber through a router, wakes it to every tick and
/// gets every idle sample; when they go it is quiet again.
#[tokio::test(flavor = "multi_thread")]
async fn an_unwatched_idle_rig_is_quiet_and_a_viewer_wakes_it() {
    let port = free_port();
    let session = zenoh::open(router(port)).await.unwrap();
    let dir = temp_dir("quiet");
    let gw = Gateway::start_with(&dir, &["--zenoh-connect", &format!("tcp/127.0.0.1:{port}")]);
    let c = gw.client();
    // Joined the router (its telemetry publisher is declared once the session is up).
    poll("the gateway joins the router", 30, || async { (zenoh_gauges(&c, &gw.url).await.1 >= 1.0).then_some(()) })
        .await;
    let quiet = poll("the idle rig goes quiet", 30, || async {
        let r = rings_per_tick(&c, &gw.url, 250.0).await;
        (r < 0.2).then_some(r)
    })
    .await;
    assert!(quiet > 0.0, "a quiet loop still rings now and then ({quiet})");

    // A WebSocket viewer at full rate.
    let mut ws = subscribe(&gw, json!({"op": "subscribe", "rig": "sim", "rate_hz": 500})).await;
    let woken = poll("a viewer wakes the loop", 30, || async {
        let r = rings_per_tick(&c, &gw.url, 250.0).await;
        (r > 0.9).then_some(r)
    })
    .await;
    // At most one ring a tick; the ticks come from the loop's snapshot, published every
    // 10 ticks, so a window of 250 may count up to 10 ticks short.
    assert!(woken <= 1.05, "{woken} rings a tick");
    // Every idle tick reaches the viewer, in order, with no gap.
    let (mut ticks, deadline) = (Vec::new(), Instant::now() + Duration::from_secs(30));
    while ticks.len() < 1000 && Instant::now() < deadline {
        let Ok(Some(Ok(Message::Text(t)))) = tokio::time::timeout(Duration::from_secs(5), ws.next()).await else {
            continue;
        };
        let v: Value = serde_json::from_str(&t).unwrap();
        if v["type"] == "samples" {
            ticks.extend(v["samples"].as_array().unwrap().iter().map(|s| s["tick"].as_u64().unwrap()));
        }
    }
    assert!(ticks.len() >= 1000, "{} idle samples in 30 s", ticks.len());
    let gaps = ticks.windows(2).filter(|w| w[1] != w[0] + 1).count();
    assert!(gaps <= 1, "{gaps} gaps in the idle samples a viewer got");
    drop(ws);
    poll("quiet again without the viewer", 30, || async {
        (rings_per_tick(&c, &gw.url, 250.0).await < 0.2).then_some(())
    })
    .await;

    // A Zenoh subscriber through the router.
    let sub = session.declare_subscriber("lab/rigs/sim/telemetry").await.unwrap();
    poll("a Zenoh subscriber wakes the loop", 30, || async {
        (rings_per_tick(&c, &gw.url, 250.0).await > 0.9).then_some(())
    })
    .await;
    let (mut n, deadline) = (0usize, Instant::now() + Duration::from_secs(30));
    while n < 1000 && Instant::now() < deadline {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(5), sub.recv_async()).await {
            let f: Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
            n += f["samples"].as_array().map_or(0, Vec::len);
        }
    }
    assert!(n >= 1000, "{n} idle samples over Zenoh in 30 s");
    drop(sub);
    poll("quiet again without the subscriber", 30, || async {
        (rings_per_tick(&c, &gw.url, 250.0).await < 0.2).then_some(())
    })
    .await;
    gw.stop();
    let _ = session.close().await;
}
