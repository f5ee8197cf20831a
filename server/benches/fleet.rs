//! The fleet's figures (issue: fleet and deployment). Prints tables; no assertions.
//!
//!     cargo bench -p server --bench fleet -- [--submits 200] [--seconds 5]
//!
//! A Zenoh router on loopback (a zenoh session in router mode, what `zenohd` runs) and two
//! real gateways (release) in client mode: `gw-a` with `--fleet` and rig `armA`, `gw-b`
//! with rig `armB`. In one run:
//! * submit latency (POST /api/v1/experiments of a 0.002 s batch run, until the 202) on
//!   gw-a for its own rig, and for gw-b's rig forwarded through the router: p50/p99;
//! * telemetry latency of a paced run (tick -> subscriber, the frame's `mono_ns`): a
//!   subscriber through the router beside one connected peer-to-peer to a third gateway
//!   that listens in peer mode.
#![allow(clippy::print_stdout)]

mod support;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use support::*;

fn router(port: u16) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"router\"").unwrap();
    c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c
}

fn session(mode: &str, endpoint: &str) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", &format!("\"{mode}\"")).unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c
}

fn fleet_toml(name: &str, rig: &str) -> String {
    format!(
        "[[rigs]]\nid = \"{rig}\"\n[fleet]\nname = \"{name}\"\ncredential = \"bench-credential\"\n\
         [quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n"
    )
}

async fn submit_latency(c: &reqwest::Client, base: &str, rig: &str, n: u64) -> (f64, f64, f64) {
    let mut v = Vec::new();
    for _ in 0..n {
        let t0 = Instant::now();
        let r = c
            .post(format!("{base}/api/v1/experiments"))
            .json(&json!({"rig": rig, "duration_s": 0.002, "pacing": "batch"}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 202, "{}", r.text().await.unwrap());
        v.push(t0.elapsed().as_nanos() as u64);
    }
    (pct(&mut v, 0.5), pct(&mut v, 0.99), pct(&mut v, 1.0))
}

/// Telemetry latencies (ns) of `rig` on `session` while `run` runs.
async fn telemetry(z: &zenoh::Session, rig: &str, run: impl std::future::Future<Output = ()>) -> Vec<u64> {
    let lat = Arc::new(Mutex::new(Vec::new()));
    let l = lat.clone();
    let sub = z
        .declare_subscriber(format!("lab/rigs/{rig}/telemetry"))
        .callback(move |s| {
            let now = rt_core::rt::clock::monotonic_ns();
            if let Ok(v) = serde_json::from_slice::<Value>(&s.payload().to_bytes()) {
                if v["samples"].as_array().is_some_and(|a| a.iter().any(|x| !x["experiment"].is_null())) {
                    l.lock().unwrap().push(now.saturating_sub(v["mono_ns"].as_u64().unwrap_or(now)));
                }
            }
        })
        .await
        .unwrap();
    run.await;
    drop(sub);
    let v = std::mem::take(&mut *lat.lock().unwrap());
    v
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let n = arg("--submits", 200);
    let secs = arg("--seconds", 5);
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let r = zenoh::open(router(port)).await.unwrap();
    let a = support::start("fleet-a", &fleet_toml("gw-a", "armA"), &["--zenoh-connect", &ep, "--fleet"]);
    let b = support::start("fleet-b", &fleet_toml("gw-b", "armB"), &["--zenoh-connect", &ep]);
    let ppeer = free_port();
    let pep = format!("tcp/127.0.0.1:{ppeer}");
    let p = support::start("fleet-p2p", &fleet_toml("gw-p", "armP"), &["--zenoh-listen", &pep]);
    let ca = client_with(&a.token);
    // Wait until gw-a lists armB.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let v: Value = ca.get(format!("{}/api/v1/rigs", a.url)).send().await.unwrap().json().await.unwrap();
        if v.as_array().unwrap().iter().any(|r| r["id"] == "armB" && r["online"] == true) {
            break;
        }
        assert!(Instant::now() < deadline, "gw-a never saw armB: {v}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    println!("# fleet benchmarks (release gateways, a loopback router, {n} submissions each)");
    println!();
    println!("| submit (202), batch run of 0.002 s | p50 ms | p99 ms | max ms |");
    println!("|---|---|---|---|");
    let local = submit_latency(&ca, &a.url, "armA", n).await;
    println!("| local rig, gw-a | {:.3} | {:.3} | {:.3} |", local.0, local.1, local.2);
    let fwd = submit_latency(&ca, &a.url, "armB", n).await;
    println!("| gw-b's rig forwarded by gw-a through the router | {:.3} | {:.3} | {:.3} |", fwd.0, fwd.1, fwd.2);

    println!();
    println!("| telemetry tick -> subscriber ({secs} s paced run) | messages | p50 ms | p99 ms | max ms |");
    println!("|---|---|---|---|---|");
    let via_router = zenoh::open(session("client", &ep)).await.unwrap();
    let cb = client_with(&b.token);
    let mut v = telemetry(&via_router, "armB", async {
        let id = run_exp(&cb, &b.url, "armB", secs as f64).await;
        wait_done(&cb, &b.url, id).await;
    })
    .await;
    println!(
        "| through the router (gateway client -> router -> client) | {} | {:.3} | {:.3} | {:.3} |",
        v.len(),
        pct(&mut v, 0.5),
        pct(&mut v, 0.99),
        pct(&mut v, 1.0)
    );
    let direct = zenoh::open(session("peer", &pep)).await.unwrap();
    let cp = client_with(&p.token);
    let mut v = telemetry(&direct, "armP", async {
        let id = run_exp(&cp, &p.url, "armP", secs as f64).await;
        wait_done(&cp, &p.url, id).await;
    })
    .await;
    println!(
        "| peer-to-peer (gateway peer -> peer) | {} | {:.3} | {:.3} | {:.3} |",
        v.len(),
        pct(&mut v, 0.5),
        pct(&mut v, 0.99),
        pct(&mut v, 1.0)
    );
    let _ = via_router.close().await;
    let _ = direct.close().await;
    support::stop(a);
    support::stop(b);
    support::stop(p);
    let _ = r.close().await;
}
