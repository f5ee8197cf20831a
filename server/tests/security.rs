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
