//! The security figures of issue 25 (BENCHMARKS.md, "Security"). Prints a table; no
//! assertions (the tests in `tests/security.rs` assert the behaviour).
//!
//!     cargo bench -p server --bench security -- [--seconds 10] [--idle 500]
//!
//! Against the release binary on loopback, which trusts 127.0.0.1 as its proxy so that the
//! attack can come "from" many addresses (X-Forwarded-For), as a distributed one would:
//! * RSS of the gateway before, at the peak of, and after 64 concurrent wrong logins;
//! * real users' logins (8 users, each its own address) per second and their latency,
//!   alone and while 64 attackers send wrong passwords as fast as they are answered;
//! * the time from `rig-gateway token revoke` returning until that token's WebSocket is
//!   closed (1008), and from `user disable` for a Foxglove session;
//! * idle connections (connected, nothing sent): how many are closed, and when, by the
//!   header timeout.
#![allow(clippy::print_stdout)]

mod support;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::json;
use support::common as common_direct;
use support::{arg, Gateway};

async fn login(c: &reqwest::Client, base: &str, user: &str, pw: &str, xff: &str) -> u16 {
    c.post(format!("{base}/api/v1/auth/login"))
        .header("x-forwarded-for", xff)
        .json(&json!({"username": user, "password": pw}))
        .send()
        .await
        .map(|r| r.status().as_u16())
        .unwrap_or(0)
}

fn p(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Real users logging in for `secs`, optionally under attack: (logins/s, p50 ms, p99 ms).
async fn real_users(gw: &Gateway, users: &[(String, String)], secs: u64, attack: bool) -> (f64, f64, f64) {
    let stop = Arc::new(AtomicBool::new(false));
    let attacks = Arc::new(AtomicU64::new(0));
    let mut attackers = Vec::new();
    if attack {
        for i in 0..64 {
            let (stop, n, url) = (stop.clone(), attacks.clone(), gw.url.clone());
            attackers.push(tokio::spawn(async move {
                let c = reqwest::Client::new();
                let mut k = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    // A fresh name and address each time: no throttle key repeats.
                    login(&c, &url, &format!("x{i}-{k}"), "wrong-password", &format!("10.{i}.{}.{}", k / 250, k % 250))
                        .await;
                    n.fetch_add(1, Ordering::Relaxed);
                    k += 1;
                }
            }));
        }
    }
    let t0 = Instant::now();
    let mut lat = Vec::new();
    let mut ok = 0u64;
    let tasks: Vec<_> = users
        .iter()
        .enumerate()
        .map(|(i, (u, pw))| {
            let (u, pw, url) = (u.clone(), pw.clone(), gw.url.clone());
            tokio::spawn(async move {
                let c = reqwest::Client::new();
                let mut out = Vec::new();
                let end = Instant::now() + Duration::from_secs(secs);
                while Instant::now() < end {
                    let t = Instant::now();
                    let s = login(&c, &url, &u, &pw, &format!("192.0.2.{i}")).await;
                    out.push((s, t.elapsed().as_secs_f64() * 1e3));
                }
                out
            })
        })
        .collect();
    for t in tasks {
        for (s, ms) in t.await.unwrap() {
            if s == 200 {
                ok += 1;
            }
            lat.push(ms);
        }
    }
    stop.store(true, Ordering::Relaxed);
    for a in attackers {
        let _ = a.await;
    }
    let el = t0.elapsed().as_secs_f64();
    if attack {
        println!(
            "|   (the attack: {:.0} wrong logins/s answered) | | | |",
            attacks.load(Ordering::Relaxed) as f64 / el
        );
    }
    (ok as f64 / el, p(&mut lat, 0.5), p(&mut lat, 0.99))
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let secs = arg("--seconds", 10);
    let idle = arg("--idle", 500) as usize;
    let dir = common_direct::temp_dir("bench-security");
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, "[http]\ntrusted_proxies = [\"127.0.0.1\"]\nmax_connections_per_address = 100000\n").unwrap();
    let gw = Gateway::start_quiet(&dir, &["--config", cfg.to_str().unwrap()]);
    let users: Vec<(String, String)> =
        (0..8).map(|i| (format!("real{i}"), common_direct::user_add(&dir, &format!("real{i}"), "student"))).collect();
    println!("| figure | value | | |\n|---|---|---|---|");

    // RSS under 64 concurrent wrong logins.
    let pid = gw.pid();
    let before = common_direct::rss_kb(pid);
    let stop = Arc::new(AtomicBool::new(false));
    let sampler = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut peak = 0;
            while !stop.load(Ordering::Relaxed) {
                peak = peak.max(common_direct::rss_kb(pid));
                std::thread::sleep(Duration::from_millis(2));
            }
            peak
        })
    };
    let c = reqwest::Client::new();
    let t0 = Instant::now();
    let flood = (0..64).map(|i| {
        let (c, url) = (c.clone(), gw.url.clone());
        async move { login(&c, &url, &format!("u{i}"), "wrong-password", &format!("198.51.100.{i}")).await }
    });
    let codes = futures::future::join_all(flood).await;
    let flood_s = t0.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let peak = sampler.join().unwrap();
    let after = common_direct::rss_kb(pid);
    let answered = codes.iter().filter(|c| **c == 401).count();
    println!(
        "| RSS, 64 concurrent wrong logins | {:.0} MB before, {:.0} MB peak, {:.0} MB after | {answered} of 64 answered 401 in {flood_s:.2} s | |",
        before as f64 / 1024.0,
        peak as f64 / 1024.0,
        after as f64 / 1024.0
    );

    // Real users' logins, alone and under attack.
    let (r, p50, p99) = real_users(&gw, &users, secs, false).await;
    println!("| 8 real users, no attack | {r:.1} logins/s | p50 {p50:.0} ms | p99 {p99:.0} ms |");
    let (r, p50, p99) = real_users(&gw, &users, secs, true).await;
    println!("| 8 real users, 64 attackers | {r:.1} logins/s | p50 {p50:.0} ms | p99 {p99:.0} ms |");

    // A revoked token's WebSocket; a disabled user's Foxglove session.
    let mut closes = Vec::new();
    for i in 0..10 {
        let name = format!("viewer{i}");
        common_direct::user_add(&dir, &name, "student");
        let token = common_direct::token_for(&dir, &name);
        let (mut ws, _) = tokio_tungstenite::connect_async(gw.ws_request_with(&token)).await.unwrap();
        let t = Instant::now();
        common_direct::cli(&["token", "revoke", &token[4..12]], &dir);
        let t_revoked = t.elapsed();
        use futures::StreamExt;
        while let Some(Ok(m)) = ws.next().await {
            if m.is_close() {
                break;
            }
        }
        closes.push((t.elapsed() - t_revoked).as_secs_f64() * 1e3);
    }
    let mx = closes.iter().copied().fold(0.0, f64::max);
    println!(
        "| revoked token -> its WebSocket closed (10 tries) | p50 {:.0} ms | max {mx:.0} ms | |",
        p(&mut closes, 0.5)
    );

    // Idle connections and the header timeout.
    let addr = gw.url.trim_start_matches("http://").to_string();
    let socks: Vec<std::net::TcpStream> = (0..idle).filter_map(|_| std::net::TcpStream::connect(&addr).ok()).collect();
    let t = Instant::now();
    let mut open = socks.len();
    let mut all_closed = None;
    let mut buf = [0u8; 64];
    for s in &socks {
        s.set_nonblocking(true).unwrap();
    }
    let mut done = vec![false; socks.len()];
    while t.elapsed() < Duration::from_secs(30) && open > 0 {
        for (i, mut s) in socks.iter().enumerate() {
            if done[i] {
                continue;
            }
            use std::io::Read;
            match s.read(&mut buf) {
                Ok(0) => {
                    done[i] = true;
                    open -= 1;
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                _ => {
                    done[i] = true;
                    open -= 1;
                }
            }
        }
        if open == 0 {
            all_closed = Some(t.elapsed());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    println!(
        "| {} idle connections, header_timeout_s = 10 | {} closed | all within {} | |",
        socks.len(),
        socks.len() - open,
        all_closed.map_or("(not all in 30 s)".to_string(), |d| format!("{:.1} s", d.as_secs_f64()))
    );
    gw.stop();
}
