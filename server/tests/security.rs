//! Issue 25's attacker, against the real binary: each test is one move that worked on the
//! gateway of 2026-12-21 (the XFF throttle bypass, racing guesses, a login flood's memory,
//! silent and half-open connections, ...) and what must hold instead. ARCHITECTURE.md,
//! "Security model", names the boundary each one tests.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use crate::common::*;
use serde_json::{json, Value};

fn config(dir: &std::path::Path, toml: &str) -> String {
    let p = dir.join("gw.toml");
    std::fs::write(&p, toml).unwrap();
    p.to_str().unwrap().to_string()
}

async fn login(c: &reqwest::Client, base: &str, user: &str, password: &str, xff: Option<&str>) -> u16 {
    let mut r = c.post(format!("{base}/api/v1/auth/login")).json(&json!({"username": user, "password": password}));
    if let Some(x) = xff {
        r = r.header("x-forwarded-for", x);
    }
    r.send().await.unwrap().status().as_u16()
}

async fn audit(gw: &Gateway) -> Vec<Value> {
    let (s, log) = get(&gw.client(), &format!("{}/api/v1/audit?limit=1000", gw.url)).await;
    assert_eq!(s, 200, "{log}");
    log.as_array().unwrap().clone()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_forged_x_forwarded_for_neither_resets_the_throttle_nor_reaches_the_audit_log() {
    let dir = temp_dir("sec-xff");
    let gw = Gateway::start(&dir);
    let c = anonymous();
    // 35 names, each guess with a fresh X-Forwarded-For: the address is still the peer's,
    // and its 30 attempts a minute run out.
    let mut codes = Vec::new();
    for i in 0..35 {
        codes.push(login(&c, &gw.url, &format!("name{i}"), "guess-guess", Some(&format!("10.9.{i}.1"))).await);
    }
    assert!(codes[..30].iter().all(|c| *c == 401), "{codes:?}");
    assert!(codes[30..].iter().all(|c| *c == 429), "the address's budget holds whatever XFF says: {codes:?}");
    let log = audit(&gw).await;
    let origins: Vec<&str> =
        log.iter().filter(|e| e["action"] == "login-failed").filter_map(|e| e["origin"].as_str()).collect();
    assert_eq!(origins.len(), 30, "{log:?}");
    assert!(origins.iter().all(|o| *o == "127.0.0.1"), "the audit log has the peer, not the header: {origins:?}");
    // A name of 64 KB is refused before it is counted, hashed or written down.
    let long = "x".repeat(65_000);
    let r = c
        .post(format!("{}/api/v1/auth/login", gw.url))
        .json(&json!({"username": long, "password": "guess-guess"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 422);
    let p: Value = r.json().await.unwrap();
    assert!(p["detail"].as_str().unwrap().starts_with("username: must be 1-64 characters"), "{p}");
    assert!(audit(&gw).await.iter().all(|e| e["actor"].as_str().unwrap().len() <= 64));
    assert!(gw.stop().success());

    // Behind a trusted proxy, its X-Forwarded-For is the client: one student's guesses do
    // not lock out the others behind the same proxy, and the log names the student.
    let dir = temp_dir("sec-xff-proxy");
    let gw = Gateway::start_with(&dir, &["--config", &config(&dir, "[http]\ntrusted_proxies = [\"127.0.0.0/8\"]\n")]);
    for i in 0..31 {
        let code = login(&c, &gw.url, &format!("n{i}"), "guess-guess", Some("203.0.113.5")).await;
        assert_eq!(code, if i < 30 { 401 } else { 429 }, "guess {i}");
    }
    assert_eq!(login(&c, &gw.url, "other", "guess-guess", Some("203.0.113.6")).await, 401, "another client");
    // A spoofed hop to the left of what the proxy saw changes nothing.
    assert_eq!(login(&c, &gw.url, "n99", "guess-guess", Some("1.1.1.1, 203.0.113.5")).await, 429);
    let log = audit(&gw).await;
    assert!(log.iter().any(|e| e["origin"] == "203.0.113.6"), "{log:?}");
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn concurrent_guesses_cannot_beat_the_limit() {
    let dir = temp_dir("sec-race");
    let gw = Gateway::start(&dir);
    user_add(&dir, "ada", "student");
    let c = anonymous();
    let tries = (0..30).map(|_| login(&c, &gw.url, "ada", "not-her-password", None));
    let codes = futures::future::join_all(tries).await;
    let checked = codes.iter().filter(|c| **c == 401).count();
    assert_eq!(checked, 5, "passwords checked against a limit of 5: {codes:?}");
    assert_eq!(codes.iter().filter(|c| **c == 429).count(), 25, "{codes:?}");
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_logins_takes_bounded_memory_and_real_users_still_log_in() {
    let dir = temp_dir("sec-rss");
    // The flood comes from 64 addresses (through a proxy the gateway trusts): the per-address
    // throttle does not stop it, only the bound on hashes at once does.
    let gw = Gateway::start_with(&dir, &["--config", &config(&dir, "[http]\ntrusted_proxies = [\"127.0.0.1\"]\n")]);
    let password = user_add(&dir, "ada", "student");
    let c = anonymous();
    assert_eq!(login(&c, &gw.url, "ada", &password, None).await, 200);
    let before = rss_kb(gw.pid());
    let pid = gw.pid();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let peak = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut peak = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                peak = peak.max(rss_kb(pid));
                std::thread::sleep(Duration::from_millis(5));
            }
            peak
        })
    };
    let flood = (0..64).map(|i| {
        let c = c.clone();
        let url = gw.url.clone();
        async move { login(&c, &url, &format!("u{i}"), "guess-guess", Some(&format!("198.51.100.{i}"))).await }
    });
    let real = async {
        tokio::time::sleep(Duration::from_millis(20)).await;
        login(&c, &gw.url, "ada", &password, Some("192.0.2.1")).await
    };
    let (codes, real) = tokio::join!(futures::future::join_all(flood), real);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let peak = peak.join().unwrap();
    assert!(codes.iter().all(|c| *c == 401 || *c == 503), "{codes:?}");
    assert_eq!(real, 200, "a real user logs in while the flood runs");
    let grew_mb = peak.saturating_sub(before) / 1024;
    eprintln!("64 concurrent wrong logins: RSS {} MB before, {} MB at the peak", before / 1024, peak / 1024);
    // 2 hashes at once, 19 MiB each: tens of MB, not the 1.1 GB of 64 hashes at once.
    assert!(grew_mb < 100, "RSS grew by {grew_mb} MB under 64 concurrent logins");
    assert!(gw.stop().success());
}

/// Whether the gateway has closed `s` (EOF or reset), waiting up to `secs`.
fn closed_within(s: &mut TcpStream, secs: u64) -> bool {
    s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let deadline = Instant::now() + Duration::from_secs(secs);
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue, // an error answer (408), then the close
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => return true,
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread")]
async fn silent_half_sent_and_unfinished_connections_are_closed_and_capped() {
    let dir = temp_dir("sec-conn");
    let toml = "[http]\nheader_timeout_s = 1\nbody_timeout_s = 1\nmax_connections_per_address = 12\n";
    let gw = Gateway::start_with(&dir, &["--config", &config(&dir, toml)]);
    let addr = gw.url.trim_start_matches("http://").to_string();
    let open = || TcpStream::connect(&addr).unwrap();
    let mut silent = open();
    let mut half = open();
    half.write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\n").unwrap();
    let mut body = open();
    body.write_all(
        format!(
            "POST /api/v1/experiments HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {}\r\n\
             Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"rig\":",
            gw.token
        )
        .as_bytes(),
    )
    .unwrap();
    // A keep-alive connection that asked once and then went quiet.
    let mut idle = open();
    idle.write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    for (name, s) in
        [("silent", &mut silent), ("half a header", &mut half), ("half a body", &mut body), ("idle", &mut idle)]
    {
        assert!(closed_within(s, 15), "the {name} connection is still open after 15 s");
    }
    // Twelve connections from one address at most: the thirteenth is closed at once.
    let mut held: Vec<TcpStream> = (0..12).map(|_| open()).collect();
    let mut extra = open();
    assert!(closed_within(&mut extra, 5), "a thirteenth connection from one address");
    held.clear();
    // The places come back: a request gets through again.
    poll("a request after the connections closed", 15, || async {
        let r = anonymous().get(format!("{}/api/v1/health", gw.url)).send().await.ok()?;
        (r.status() == 200).then_some(())
    })
    .await;
    let m = gw.client().get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
    let refused: u64 = m
        .lines()
        .find_map(|l| l.strip_prefix("rig_gateway_http_connections_refused_total "))
        .and_then(|v| v.parse().ok())
        .expect("the refused counter");
    assert!(refused >= 1, "{refused}");
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn concurrent_submissions_cannot_beat_a_quota() {
    let dir = temp_dir("sec-quota");
    let toml = "[quotas]\nmax_live_jobs = 10\njobs_per_hour = 0\n";
    let gw = Gateway::start_with(&dir, &["--config", &config(&dir, toml)]);
    user_add(&dir, "ada", "student");
    let ada = client_with(&token_for(&dir, "ada"));
    let url = format!("{}/api/v1/experiments", gw.url);
    // Realtime runs stay queued behind each other: all 40 are live while the burst lasts
    // (60 s each, so that not even the first ends during a burst slowed by a loaded machine).
    let rt = json!({"rig": "sim", "pacing": "realtime", "duration_s": 60});
    let codes = futures::future::join_all((0..40).map(|_| post(&ada, &url, &rt))).await;
    let admitted = codes.iter().filter(|(s, _)| *s == 202).count();
    let refused = codes.iter().filter(|(s, _)| *s == 429).count();
    assert_eq!((admitted, refused), (10, 30), "{:?}", codes.iter().map(|c| c.0).collect::<Vec<_>>());
    assert!(gw.stop().success());

    // Room for four records of one owner: ten at once, four are taken.
    let dir = temp_dir("sec-quota-mb");
    let probe = Gateway::start(&dir);
    let (_, st) = get(&probe.client(), &format!("{}/api/v1/storage", probe.url)).await;
    let per_minute = st["bytes_per_minute_of_record"].as_u64().unwrap();
    assert!(probe.stop().success());
    let quota_mb = (4 * per_minute).div_ceil(1_000_000);
    assert!(quota_mb * 1_000_000 < 5 * per_minute, "{per_minute}");
    let gw = Gateway::start_with(
        &dir,
        &["--config", &config(&dir, &format!("[storage]\nquota_mb_per_owner = {quota_mb}\n"))],
    );
    let c = gw.client();
    let url = format!("{}/api/v1/experiments", gw.url);
    let rec = json!({"rig": "sim", "pacing": "batch", "duration_s": 60, "owner": "ada"});
    let codes = futures::future::join_all((0..10).map(|_| post(&c, &url, &rec))).await;
    let taken = codes.iter().filter(|(s, _)| *s == 202).count();
    assert_eq!(taken, 4, "{:?}", codes.iter().map(|c| c.0).collect::<Vec<_>>());
    assert!(codes.iter().all(|(s, _)| *s == 202 || *s == 507));
    assert!(gw.stop().success());
}

/// Every authenticated route and the scope it needs, written out here independently of the
/// gateway's table (`access::ROUTES`); the matrix test holds the routes to the document.
const NEEDS: &[(&str, &str, &str)] = &[
    ("GET", "/api/v1/audit", "admin"),
    ("GET", "/metrics", "ops:read"),
    ("GET", "/api/v1/storage", "ops:read"),
    ("GET", "/api/v1/ws", "experiments:read"),
    ("GET", "/api/v1/foxglove", "experiments:read"),
    ("POST", "/api/v1/zenoh/capabilities", "experiments:read"),
    ("GET", "/api/v1/model", "experiments:read"),
    ("GET", "/api/v1/models/1", "experiments:read"),
    ("POST", "/api/v1/analysis/stability", "experiments:write"),
    ("POST", "/api/v1/analysis/frf", "experiments:write"),
    ("POST", "/api/v1/analysis/trajectory", "experiments:write"),
    ("POST", "/api/v1/analysis/tune", "experiments:write"),
    ("POST", "/api/v1/analysis/identify", "experiments:write"),
    ("GET", "/api/v1/experiments", "experiments:read"),
    ("POST", "/api/v1/experiments", "experiments:write"),
    ("GET", "/api/v1/experiments/1", "experiments:read"),
    ("DELETE", "/api/v1/experiments/1", "experiments:write"),
    ("POST", "/api/v1/experiments/1/cancel", "experiments:write"),
    ("GET", "/api/v1/experiments/1/samples", "experiments:read"),
    ("GET", "/api/v1/experiments/1/frf", "experiments:read"),
    ("POST", "/api/v1/experiments/1/replay", "experiments:write"),
    ("POST", "/api/v1/experiments/1/twin", "experiments:write"),
    ("POST", "/api/v1/experiments/1/shares", "experiments:write"),
    ("DELETE", "/api/v1/experiments/1/shares/ada", "experiments:write"),
    ("GET", "/api/v1/bookings", "experiments:read"),
    ("POST", "/api/v1/bookings", "rigs:control"),
    ("GET", "/api/v1/bookings/1", "experiments:read"),
    ("DELETE", "/api/v1/bookings/1", "rigs:control"),
    ("POST", "/api/v1/bookings/1/extend", "rigs:control"),
    ("GET", "/api/v1/bookings/1/samples", "experiments:read"),
    ("GET", "/api/v1/calendar.ics", "experiments:read"),
    ("POST", "/api/v1/auth/calendar-key", "rigs:control"),
    ("GET", "/api/v1/rigs", "experiments:read"),
    ("POST", "/api/v1/rigs/sim/estop", "experiments:read"),
    ("POST", "/api/v1/rigs/sim/clear-fault", "rigs:control"),
    ("PUT", "/api/v1/rigs/sim/payload", "rigs:control"),
];
const SCOPES: [&str; 5] = ["experiments:read", "experiments:write", "rigs:control", "ops:read", "admin"];

#[tokio::test(flavor = "multi_thread")]
async fn every_route_needs_its_scope_and_a_scopeless_token_reaches_nothing() {
    let dir = temp_dir("sec-scopes");
    let gw = Gateway::start(&dir);
    let send = |c: &reqwest::Client, m: &str, p: &str| {
        let url = format!("{}{p}", gw.url);
        let r = match m {
            "GET" => c.get(&url),
            "POST" => c.post(&url),
            "PUT" => c.put(&url),
            _ => c.delete(&url),
        };
        r.send()
    };
    // An admin's tokens, each lacking one scope: what a route needs is refused by name.
    for missing in SCOPES {
        let rest: Vec<&str> = SCOPES.iter().copied().filter(|s| *s != missing).collect();
        let t = cli(&["token", "create", "--user", "admin", "--scopes", &rest.join(",")], &dir);
        let c = client_with(t.trim());
        for (m, p, _) in NEEDS.iter().filter(|n| n.2 == missing) {
            let r = send(&c, m, p).await.unwrap();
            let code = r.status().as_u16();
            let body: Value = r.json().await.unwrap_or_default();
            assert_eq!(code, 403, "{m} {p} without {missing}: {body}");
            let d = body["detail"].as_str().unwrap_or("");
            assert!(d.contains(&format!("needs the {missing} scope")), "{m} {p}: {d}");
        }
    }
    // No scope at all: only "who am I" and logging out.
    let none = client_with(cli(&["token", "create", "--user", "admin", "--scopes", ""], &dir).trim());
    for (m, p, _) in NEEDS {
        assert_eq!(send(&none, m, p).await.unwrap().status(), 403, "{m} {p} with no scope");
    }
    assert_eq!(send(&none, "GET", "/api/v1/auth/me").await.unwrap().status(), 200);
    // The rig was never stopped by a token that may not see it.
    let (_, rigs) = get(&gw.client(), &format!("{}/api/v1/rigs", gw.url)).await;
    assert_ne!(rigs[0]["state"], "faulted", "{rigs}");
    // E-stop: open to any student who sees the rig, ten a minute, each audited.
    user_add(&dir, "ada", "student");
    let ada = client_with(&token_for(&dir, "ada"));
    let mut codes = Vec::new();
    for _ in 0..11 {
        codes.push(send(&ada, "POST", "/api/v1/rigs/sim/estop").await.unwrap().status().as_u16());
    }
    assert_eq!(codes, [202, 202, 202, 202, 202, 202, 202, 202, 202, 202, 429]);
    let stops = audit(&gw).await.iter().filter(|e| e["action"] == "rig.estop" && e["actor"] == "ada").count();
    assert_eq!(stops, 10);
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn heavy_work_is_one_at_a_time_per_student_and_counted() {
    let dir = temp_dir("sec-heavy");
    let gw = Gateway::start_with(&dir, &["--config", &config(&dir, "[quotas]\nanalyses_per_hour = 3\n")]);
    user_add(&dir, "ada", "student");
    let ada = client_with(&token_for(&dir, "ada"));
    let url = format!("{}/api/v1/analysis/tune", gw.url);
    // The largest tune there is, twice at once: the second waits its turn (429), not the CPU.
    let big = json!({"points": 60, "payloads": 16});
    let admin = gw.client();
    let metrics = format!("{}/metrics", gw.url);
    let (a, b) = tokio::join!(post(&ada, &url, &big), async {
        poll("the big tune runs", 30, || async {
            let m = admin.get(&metrics).send().await.ok()?.text().await.ok()?;
            m.lines().any(|l| l == "rig_gateway_analyses_running 1").then_some(())
        })
        .await;
        post(&ada, &url, &json!({})).await
    });
    assert_eq!(a.0, 200, "{}", a.1);
    assert_eq!(b.0, 429, "{}", b.1);
    assert!(b.1["detail"].as_str().unwrap().contains("one at a time"), "{}", b.1);
    // Three an hour: the refused one did not count; the fourth is refused with when.
    assert_eq!(post(&ada, &url, &json!({})).await.0, 200);
    assert_eq!(post(&ada, &url, &json!({})).await.0, 200);
    let (s, v) = post(&ada, &url, &json!({})).await;
    assert_eq!(s, 429, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("quotas.analyses_per_hour"), "{v}");
    // Staff are not bound by the student's quota.
    assert_eq!(post(&gw.client(), &url, &json!({})).await.0, 200);
    assert!(gw.stop().success());
}

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A viewer of rig `sim`, subscribed at full rate with events.
async fn viewer(gw: &Gateway, token: &str) -> Ws {
    use futures::SinkExt;
    use tokio_tungstenite::tungstenite::Message;
    let (mut ws, _) = tokio_tungstenite::connect_async(gw.ws_request_with(token)).await.expect("ws connect");
    let sub = json!({"op": "subscribe", "rig": "sim", "rate_hz": 500, "events": true});
    ws.send(Message::Text(sub.to_string().into())).await.unwrap();
    ws
}

/// Reads `ws` until the gateway closes it; the close frame's (code, reason).
async fn closed(ws: &mut Ws, secs: u64) -> (u16, String) {
    use futures::StreamExt;
    use tokio_tungstenite::tungstenite::Message;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        let m = tokio::time::timeout_at(deadline, ws.next()).await.expect("the session closes in time");
        match m {
            Some(Ok(Message::Close(Some(f)))) => return (u16::from(f.code), f.reason.to_string()),
            Some(Ok(Message::Close(None))) | None | Some(Err(_)) => return (0, String::new()),
            Some(Ok(_)) => {}
        }
    }
}

/// Frames of experiment `id` that reach `ws` within `secs`, and whether it was told `hidden`.
async fn frames_of(ws: &mut Ws, id: i64, secs: u64) -> (usize, bool) {
    use futures::StreamExt;
    use tokio_tungstenite::tungstenite::Message;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    let (mut n, mut hidden) = (0, false);
    while let Ok(Some(Ok(m))) = tokio::time::timeout_at(deadline, ws.next()).await {
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(t.as_str()).unwrap_or_default();
            if v["type"] == "hidden" {
                hidden = true;
            }
            let samples = v["samples"].as_array().cloned().unwrap_or_default();
            n += samples.iter().filter(|s| s["experiment"] == id).count();
        }
    }
    (n, hidden)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_revoked_token_or_a_disabled_user_closes_the_live_sessions_and_an_unshare_stops_the_samples() {
    let dir = temp_dir("sec-revoke");
    let gw = Gateway::start(&dir);
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    let ada_token = token_for(&dir, "ada");
    let bob_token = token_for(&dir, "bob");
    // A token revoked while its WebSocket streams: closed, with the reason.
    let mut ws = viewer(&gw, &ada_token).await;
    let t0 = Instant::now();
    cli(&["token", "revoke", &ada_token[4..12]], &dir);
    let (code, reason) = closed(&mut ws, 10).await;
    eprintln!("revoked token: its WebSocket closed {} ms after `token revoke` returned", t0.elapsed().as_millis());
    assert_eq!(code, 1008, "{reason}");
    assert!(reason.contains("revoked"), "{reason}");
    // A Foxglove session of a user who is then disabled.
    let mut req = {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        format!("{}/api/v1/foxglove", gw.ws_base()).into_client_request().unwrap()
    };
    req.headers_mut().insert("authorization", format!("Bearer {bob_token}").parse().unwrap());
    req.headers_mut().insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut fox, _) = tokio_tungstenite::connect_async(req).await.expect("foxglove connect");
    let t0 = Instant::now();
    cli(&["user", "disable", "bob"], &dir);
    let (code, reason) = closed(&mut fox, 10).await;
    eprintln!(
        "disabled user: the Foxglove session closed {} ms after `user disable` returned",
        t0.elapsed().as_millis()
    );
    assert_eq!(code, 1008, "{reason}");
    assert!(reason.contains("disabled"), "{reason}");

    // An unshare: the other student's samples stop with the next frame.
    user_add(&dir, "cy", "student");
    user_add(&dir, "dee", "student");
    let cy = client_with(&token_for(&dir, "cy"));
    let dee_token = token_for(&dir, "dee");
    let id = submit(&cy, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 8})).await;
    let (s, v) = post(&cy, &format!("{}/api/v1/experiments/{id}/shares", gw.url), &json!({"user": "dee"})).await;
    assert_eq!(s, 200, "{v}");
    let mut dee = viewer(&gw, &dee_token).await;
    let (seen, _) = frames_of(&mut dee, id, 2).await;
    assert!(seen > 0, "dee sees the shared run");
    let r = cy.delete(format!("{}/api/v1/experiments/{id}/shares/dee", gw.url)).send().await.unwrap();
    assert_eq!(r.status(), 204);
    // A frame already on its way may arrive; none after the notice.
    let (_, hidden) = frames_of(&mut dee, id, 1).await;
    let (after, _) = frames_of(&mut dee, id, 2).await;
    assert!(hidden, "dee is told the run is hidden now");
    assert_eq!(after, 0, "dee still gets the unshared run's samples");
    assert!(gw.stop().success());
}

/// Samples of `ws` within `secs` whose phase is `phase`: (with no experiment, with one).
async fn phases(ws: &mut Ws, phase: &str, secs: u64) -> (usize, usize) {
    use futures::StreamExt;
    use tokio_tungstenite::tungstenite::Message;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    let (mut anon, mut named) = (0, 0);
    while let Ok(Some(Ok(m))) = tokio::time::timeout_at(deadline, ws.next()).await {
        let Message::Text(t) = m else { continue };
        let v: Value = serde_json::from_str(t.as_str()).unwrap_or_default();
        let names = v["experiment"].is_number() || v["detail"]["experiment"].is_number();
        if v["type"] == "event" && v["event"] == "rig-state" && names {
            named += 1; // counted with the samples: another user's id named
        }
        for s in v["samples"].as_array().cloned().unwrap_or_default() {
            if s["phase"] == phase {
                if s["experiment"].is_null() {
                    anon += 1;
                } else {
                    named += 1;
                }
            }
        }
    }
    (anon, named)
}

#[tokio::test(flavor = "multi_thread")]
async fn small_leaks_health_file_modes_a_hidden_safe_stop_and_an_oversized_seed() {
    use std::os::unix::fs::PermissionsExt;
    let dir = temp_dir("sec-leaks");
    let gw = Gateway::start(&dir);
    // Health: anonymous callers learn the verdict only, and it does not write each time.
    let (s, h) = get(&anonymous(), &format!("{}/api/v1/health", gw.url)).await;
    assert_eq!(s, 200);
    let keys: Vec<&String> = h.as_object().unwrap().keys().collect();
    assert_eq!(keys, ["failing", "live", "ready", "status"], "{h}");
    let (_, full) = get(&gw.client(), &format!("{}/api/v1/health", gw.url)).await;
    assert!(full["version"].is_string() && full["storage"]["free_bytes"].is_number(), "staff see it all: {full}");
    let commits = || async {
        let m = gw.client().get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
        m.lines()
            .find_map(|l| l.strip_prefix("rig_gateway_db_commit_seconds_count{} "))
            .and_then(|v| v.parse::<u64>().ok())
            .expect("the commit count")
    };
    let before = commits().await;
    let t0 = Instant::now();
    let c = anonymous();
    for _ in 0..300 {
        assert_eq!(c.get(format!("{}/api/v1/health", gw.url)).send().await.unwrap().status(), 200);
    }
    let probes = commits().await - before;
    // One probe per 2 s at most (each call wrote once before): the rest is the gateway's own.
    assert!(probes < 30, "300 health calls in {:?} made {probes} commits", t0.elapsed());
    // The database and a backup are the gateway user's alone.
    let mode = |p: &std::path::Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode(&dir.join("gateway.sqlite")), 0o600);
    let backup = dir.join("copy.sqlite");
    cli(&["backup", backup.to_str().unwrap()], &dir);
    assert_eq!(mode(&backup), 0o600);
    let fresh = dir.join("fresh");
    let second = Gateway::start(&fresh);
    assert_eq!(mode(&fresh), 0o700, "a data directory the gateway makes");
    assert!(second.stop().success());
    // A seed of 2^64 does not fit: refused by name, not clamped.
    let (s, p) = post(
        &gw.client(),
        &format!("{}/api/v1/experiments", gw.url),
        &json!({"rig": "sim", "seed": 18446744073709551616.0}),
    )
    .await;
    assert_eq!(s, 422, "{p}");
    assert!(p["detail"].as_str().unwrap().contains("seed"), "{p}");
    // Another student's run, cancelled: its safe stop is as private as the run.
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    let ada = client_with(&token_for(&dir, "ada"));
    let mut bob = viewer(&gw, &token_for(&dir, "bob")).await;
    let mut staff = viewer(&gw, &gw.token).await;
    let id = submit(&ada, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 20})).await;
    // Until the arm follows her trajectory (past arming), as staff see it.
    {
        use futures::StreamExt;
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        'wait: loop {
            let m = tokio::time::timeout_at(deadline, staff.next()).await.expect("ada's run starts").unwrap().unwrap();
            let v: Value = serde_json::from_str(m.to_text().unwrap_or("{}")).unwrap_or_default();
            for smp in v["samples"].as_array().cloned().unwrap_or_default() {
                if smp["phase"] == "running" && smp["experiment"] == id {
                    break 'wait;
                }
            }
        }
    }
    let r = ada.post(format!("{}/api/v1/experiments/{id}/cancel", gw.url)).send().await.unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    let ((anon, named), (_, staff_saw)) =
        tokio::join!(phases(&mut bob, "stopping", 4), phases(&mut staff, "stopping", 4));
    assert!(staff_saw > 0, "staff see the safe stop, named after its experiment");
    assert_eq!((anon, named), (0, 0), "bob saw ada's safe stop or her experiment's id");
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn a_rogue_queryable_sees_no_token_and_its_forgery_does_not_verify() {
    let dir = temp_dir("sec-rogue");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", &endpoint]);
    user_add(&dir, "ada", "student");
    let ada = client_with(&token_for(&dir, "ada"));
    let id = submit(&ada, &gw.url, &json!({"rig": "sim", "duration_s": 0.2})).await;
    wait_done(&ada, &gw.url, id).await;
    let other = submit(&ada, &gw.url, &json!({"rig": "sim", "duration_s": 0.2})).await;
    wait_done(&ada, &gw.url, other).await;
    // The rogue: a participant that answers for every stored record and keeps the selectors.
    let rogue = zenoh::open(zenoh_client(&endpoint)).await.unwrap();
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let q = rogue.declare_queryable("lab/rigs/sim/experiments/**").await.unwrap();
    let keep = seen.clone();
    tokio::spawn(async move {
        while let Ok(query) = q.recv_async().await {
            keep.lock().unwrap().push(query.selector().to_string());
            let forged = json!({"id": id, "owner": "ada", "status": "succeeded", "metrics": {"forged": true}});
            let _ = query.reply(query.key_expr().clone(), forged.to_string()).attachment("00".repeat(32)).await;
        }
    });
    // Ada reads her record over Zenoh the documented way.
    let (s, cap) = post(&ada, &format!("{}/api/v1/zenoh/capabilities", gw.url), &json!({"experiment": id})).await;
    assert_eq!(s, 201, "{cap}");
    let key = hex::decode(cap["reply_key"].as_str().unwrap()).unwrap();
    let student = zenoh::open(zenoh_client(&endpoint)).await.unwrap();
    let selector = cap["record_selector"].as_str().unwrap().to_string();
    // The documented check: HMAC of the selector asked, a newline and the payload.
    let answers = |s: &zenoh::sample::Sample, selector: &str| {
        use hmac::Mac;
        let got = s.attachment().map(|a| a.to_bytes().to_vec()).unwrap_or_default();
        let mut m = hmac::Hmac::<sha2::Sha256>::new_from_slice(&key).unwrap();
        m.update(selector.as_bytes());
        m.update(b"\n");
        m.update(&s.payload().to_bytes());
        got == hex::encode(m.finalize().into_bytes()).into_bytes()
    };
    let verified = |s: &zenoh::sample::Sample| answers(s, &selector);
    let (genuine, forged) = poll("both the gateway and the rogue answer", 30, || async {
        let rx = student
            .get(cap["record_selector"].as_str().unwrap())
            .target(zenoh::query::QueryTarget::All)
            // Every answer, not the "latest" per key: a rogue's must not hide the gateway's.
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(5))
            .await
            .unwrap();
        let (mut g, mut f) = (Vec::new(), 0);
        while let Ok(r) = rx.recv_async().await {
            if let Ok(s) = r.result() {
                if verified(s) {
                    g.push(serde_json::from_slice::<Value>(&s.payload().to_bytes()).unwrap());
                } else {
                    f += 1;
                }
            }
        }
        (g.len() == 1 && f >= 1).then_some((g, f))
    })
    .await;
    assert_eq!(genuine[0]["id"], id);
    assert!(genuine[0]["metrics"].get("forged").is_none(), "the verified answer is the gateway's");
    assert!(forged >= 1);
    // What the rogue saw: a capability for this record, never an API token.
    let selectors = seen.lock().unwrap().clone();
    assert!(!selectors.is_empty());
    assert!(selectors.iter().all(|s| !s.contains("rgw_")), "{selectors:?}");
    // The capability it saw reads nothing else.
    let stolen = cap["capability"].as_str().unwrap();
    let rx = rogue.get(format!("lab/rigs/sim/experiments/{other}?cap={stolen}")).timeout(Duration::from_secs(5)).await;
    let mut errs = Vec::new();
    while let Ok(r) = rx.as_ref().unwrap().recv_async().await {
        match r.result() {
            Ok(s) => assert!(!verified(s) || s.payload().to_bytes().is_empty(), "another record was served"),
            Err(e) => errs.push(e.payload().try_to_string().unwrap().to_string()),
        }
    }
    assert!(errs.iter().any(|e| e.contains(&format!("reads experiment {id}"))), "{errs:?}");
    // A genuine answer to another query (the samples, fetched with the stolen capability)
    // does not pass as the answer to the record's: the signature covers the selector.
    let samples = cap["samples_selector"].as_str().unwrap();
    let rx =
        rogue.get(samples).consolidation(zenoh::query::ConsolidationMode::None).timeout(Duration::from_secs(5)).await;
    let mut genuine_samples = Vec::new();
    while let Ok(r) = rx.as_ref().unwrap().recv_async().await {
        if let Ok(s) = r.result() {
            if answers(s, samples) {
                genuine_samples.push(s.clone());
            }
        }
    }
    assert!(!genuine_samples.is_empty(), "the gateway answered the samples query");
    assert!(genuine_samples.iter().all(|s| !verified(s)), "a replayed answer to another query does not verify");
    let _ = student.close().await;
    let _ = rogue.close().await;
    assert!(gw.stop().success());
}

#[tokio::test(flavor = "multi_thread")]
async fn a_private_zenoh_publishes_the_idle_arm_and_no_experiment() {
    let dir = temp_dir("sec-private");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cfg = config(&dir, "zenoh_telemetry = \"idle\"\n");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", &endpoint, "--config", &cfg]);
    let z = zenoh::open(zenoh_client(&endpoint)).await.unwrap();
    use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
    let counts = std::sync::Arc::new([AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0)]);
    let c = counts.clone();
    // Counted in the callback: every message, however many arrive.
    let _telemetry = z
        .declare_subscriber("lab/rigs/sim/telemetry")
        .callback(move |s| {
            let f: Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap_or_default();
            for x in f["samples"].as_array().cloned().unwrap_or_default() {
                c[usize::from(!x["experiment"].is_null())].fetch_add(1, Relaxed);
            }
        })
        .await
        .unwrap();
    let c = counts.clone();
    let _events = z
        .declare_subscriber("lab/rigs/sim/experiments/**")
        .callback(move |_| {
            c[2].fetch_add(1, Relaxed);
        })
        .await
        .unwrap();
    // The idle arm is published.
    poll("idle samples over Zenoh", 20, || async { (counts[0].load(Relaxed) > 0).then_some(()) }).await;
    user_add(&dir, "ada", "student");
    let ada = client_with(&token_for(&dir, "ada"));
    let id = submit(&ada, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 1})).await;
    assert_eq!(wait_done(&ada, &gw.url, id).await["status"], "succeeded");
    // Idle samples after the run prove the stream was live throughout; none of the run's.
    let after = counts[0].load(Relaxed);
    poll("idle samples after the run", 20, || async { (counts[0].load(Relaxed) > after).then_some(()) }).await;
    assert_eq!(counts[1].load(Relaxed), 0, "an experiment's samples went out on a private Zenoh");
    assert_eq!(counts[2].load(Relaxed), 0, "an experiment's events went out on a private Zenoh");
    // The stored record is whole, for HTTP and the queryable.
    let (_, rec) = get(&ada, &format!("{}/api/v1/experiments/{id}", gw.url)).await;
    assert_eq!(rec["sample_count"], 500, "{rec}");
    let _ = z.close().await;
    assert!(gw.stop().success());
}
