//! Full-rate fan-out against the Foxglove SDK's server, side by side in one run (issue 30).
//! Prints tables; no assertions.
//!
//!     cargo bench -p server --bench fanout -- [--seconds 5] [--start 100] [--max 1600] [--step 25]
//!         [--only gw-json,sdk-json,gw-binary,sdk-binary,gw-foxglove]
//!
//! The servers under test, each in its own process:
//! * the real `rig-gateway` (release), its paced `sim` rig idle (the loop runs at 500 Hz and
//!   every viewer of the rig gets the idle arm's samples), the viewers a student: its own
//!   WebSocket `/api/v1/ws` in JSON (`gw-json`) and binary (`gw-binary`), and its Foxglove
//!   endpoint `/api/v1/foxglove` (`gw-foxglove`, one JSON message per sample);
//! * the Foxglove SDK 0.30.3 `WebSocketServer` (`bench/foxglove-sdk-server`, built on first
//!   use into `target/peers`), fed by a thread on the same 2 ms absolute deadline with the
//!   gateway's own frames: JSON (`sdk-json`) and binary (`sdk-binary`), one per tick.
//!
//! The clients are a third process (this bench binary again, `--client`): one tokio runtime
//! with 2 worker threads, tokio-tungstenite with a 4 KiB read buffer, N connections each
//! subscribed at full rate. Once all N are subscribed it waits 1 s, then records for
//! `--seconds`: latency = CLOCK_MONOTONIC at receipt - the frame's `mono_ns` (the tick's wake
//! time; the Foxglove endpoint's message time against the wall clock), and loss = the gaps in
//! `tick` plus any lag notice. A step passes with p99 <= 50 ms and nothing lost.
//!
//! The search is interleaved: every contender still searching takes its next step in turn
//! (N doubles from `--start` until a step fails, then the gap is bisected to `--step`), so
//! that the contenders share the same minutes of this noisy VM. The server's CPU over each
//! step is read from `/proc/PID/stat`.
#![allow(clippy::print_stdout)]

mod support;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use serde_json::Value;
use support::viewers::{client_main, Proto};
use support::*;

/// A p99 at most this (ms) and nothing lost passes a step.
const P99_MS: f64 = 50.0;

// ---------------------------------------------------------------------------------------
// The driver.

/// The SDK server's binary, built on first use (outside the workspace: see its Cargo.toml).
fn sdk_server_binary(root: &std::path::Path) -> std::path::PathBuf {
    let bin = root.join("target/peers/release/foxglove-sdk-server");
    let manifest = root.join("bench/foxglove-sdk-server/Cargo.toml");
    eprintln!("building the Foxglove SDK server (bench/foxglove-sdk-server) into target/peers ...");
    let ok = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["build", "--release", "--quiet", "--manifest-path"])
        .arg(&manifest)
        .arg("--target-dir")
        .arg(root.join("target/peers"))
        .env_remove("RUSTC_WORKSPACE_WRAPPER")
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(ok && bin.exists(), "could not build {}", manifest.display());
    bin
}

struct SdkServer {
    child: Child,
    port: u16,
}

impl SdkServer {
    fn start(bin: &std::path::Path) -> Self {
        let mut child = Command::new(bin)
            .args(["--port", "0"])
            .env("RUST_LOG", "error")
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the SDK server");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let port = line.trim().strip_prefix("listening ").and_then(|p| p.parse().ok()).expect("the SDK server's port");
        Self { child, port }
    }
}

impl Drop for SdkServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[derive(Debug, Clone)]
struct Row {
    n: u64,
    fig: Value,
    cores: f64,
}

impl Row {
    fn passes(&self) -> bool {
        self.fig["p99"].as_f64().is_some_and(|p| p <= P99_MS) && self.fig["lost"].as_u64() == Some(0)
    }
}

/// One step: `n` clients of `proto` in their own process; the figures and the server's cores.
fn step(proto: Proto, n: u64, secs: u64, url: &str, token: &str, server_pid: u32) -> Row {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--client", "--proto", proto.name(), "--url", url, "--token", token])
        .args(["--n", &n.to_string(), "--seconds", &secs.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the client process");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let (mut c0, mut t0) = (0.0, Instant::now());
    let mut fig = Value::Null;
    for line in lines.by_ref().map_while(Result::ok) {
        if line == "recording" {
            (c0, t0) = (cpu_s(&server_pid.to_string()), Instant::now());
        } else if line.starts_with('{') {
            fig = serde_json::from_str(&line).unwrap_or_default();
            break;
        }
    }
    let cores = (cpu_s(&server_pid.to_string()) - c0) / t0.elapsed().as_secs_f64();
    let _ = child.wait();
    Row { n, fig, cores }
}

/// A contender's search: N doubles until a step fails, then the gap is bisected.
struct Search {
    proto: Proto,
    pass: u64,
    fail: Option<u64>,
    next: Option<u64>,
    rows: Vec<Row>,
}

impl Search {
    fn after(&mut self, row: Row, max: u64, step: u64) {
        let n = row.n;
        if row.passes() {
            self.pass = self.pass.max(n);
        } else {
            self.fail = Some(self.fail.map_or(n, |f| f.min(n)));
        }
        self.rows.push(row);
        self.next = match self.fail {
            None if n * 2 <= max => Some(n * 2),
            None => None,
            Some(f) if f - self.pass > step => Some((self.pass + f) / 2 / step * step).filter(|&m| m > self.pass),
            Some(_) => None,
        };
    }
}

fn driver_main() {
    let secs = arg("--seconds", 5);
    let (start, max, stepn) = (arg("--start", 100), arg("--max", 1600), arg("--step", 25));
    let only: Vec<Proto> = match sarg("--only") {
        Some(s) => {
            s.split(',').map(|p| Proto::from_name(p).unwrap_or_else(|| panic!("unknown contender {p}"))).collect()
        }
        None => Proto::ALL.to_vec(),
    };
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf();
    let sdk_bin = only.iter().any(|p| p.sdk()).then(|| sdk_server_binary(&root));

    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    // Every client comes from 127.0.0.1: lift the per-address cap (256 by default).
    let toml = "[[rigs]]\nid = \"sim\"\n[quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n\
                [http]\nmax_connections_per_address = 8192\nmax_connections = 8192\n";
    let gw = support::start("fanout", toml, &["--zenoh-listen", "off"]);
    gw.cli(&["user", "add", "ada", "--role", "student"]);
    let token = gw.cli(&["token", "create", "--user", "ada"]);
    let sdk = sdk_bin.as_deref().map(SdkServer::start);
    let sdk_pid = sdk.as_ref().map_or(0, |s| s.child.id());
    let sdk_url = sdk.as_ref().map(|s| format!("ws://127.0.0.1:{}/", s.port)).unwrap_or_default();
    // The gateway is up and answering: a first request so nothing is lazily set up mid-step.
    rt.block_on(async {
        let c = client_with(&token);
        let r = c.get(format!("{}/api/v1/rigs", gw.url)).send().await.unwrap();
        assert!(r.status().is_success());
    });

    println!("# Full-rate fan-out: the gateway against the Foxglove SDK 0.30.3 server");
    println!();
    println!(
        "gateway pid {} (release, paced `sim` rig idle at 500 Hz, viewers a student), SDK server pid {sdk_pid}; \
         clients in their own process (2 worker threads, 4 KiB read buffer); {secs} s recorded per step; \
         {} cores on this machine",
        gw.pid(),
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!();
    println!("| contender | clients | samples | samples/s | lost | p50 ms | p99 ms | p99.9 ms | max ms | server cores | pass |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut searches: Vec<Search> =
        only.iter().map(|&proto| Search { proto, pass: 0, fail: None, next: Some(start), rows: Vec::new() }).collect();
    while searches.iter().any(|s| s.next.is_some()) {
        for s in searches.iter_mut() {
            let Some(n) = s.next else { continue };
            let (url, pid) = match s.proto {
                Proto::GwJson | Proto::GwBinary => (gw.ws_url(), gw.pid()),
                Proto::GwFoxglove => (format!("{}/api/v1/foxglove", gw.ws_base()), gw.pid()),
                Proto::SdkJson | Proto::SdkBinary => (sdk_url.clone(), sdk_pid),
            };
            let row = step(s.proto, n, secs, &url, &token, pid);
            let f = &row.fig;
            let samples = f["samples"].as_u64().unwrap_or(0);
            println!(
                "| {} | {n} | {samples} | {:.0} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {} |",
                s.proto.name(),
                samples as f64 / f["seconds"].as_f64().unwrap_or(1.0),
                f["lost"],
                f["p50"].as_f64().unwrap_or(f64::NAN),
                f["p99"].as_f64().unwrap_or(f64::NAN),
                f["p999"].as_f64().unwrap_or(f64::NAN),
                f["max"].as_f64().unwrap_or(f64::NAN),
                row.cores,
                if row.passes() { "yes" } else { "no" }
            );
            s.after(row, max, stepn);
        }
    }
    println!();
    println!("| contender | largest N with p99 <= {P99_MS} ms and nothing lost | smallest failing N |");
    println!("|---|---|---|");
    for s in &searches {
        let fail = s.fail.map_or_else(|| format!("none up to --max {max}"), |f| f.to_string());
        println!("| {} | **{}** | {fail} |", s.proto.title(), s.pass);
    }
    let best = |p: Proto| searches.iter().find(|s| s.proto == p).map(|s| s.pass);
    for (gw_p, sdk_p) in [(Proto::GwJson, Proto::SdkJson), (Proto::GwBinary, Proto::SdkBinary)] {
        if let (Some(g), Some(k)) = (best(gw_p), best(sdk_p)) {
            println!();
            println!("{} / {}: **{:.2}x** (goal >= 1.5x)", gw_p.name(), sdk_p.name(), g as f64 / k.max(1) as f64);
        }
    }
    drop(sdk);
    support::stop(gw);
}

fn main() {
    support::driver_or_client(driver_main, client_main);
}
