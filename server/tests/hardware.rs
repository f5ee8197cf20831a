//! Real rigs (kinds "udp" and "serial") against the real binaries: the gateway with the
//! `rig-emulator` behind UDP and behind a pseudo-terminal. The paper's experiment over HTTP
//! on each gives metrics close to the pure simulation of the same request; a batch job on a
//! real rig is refused naming the field; the link shows in `GET /api/v1/rigs` and `/metrics`;
//! and kill -9 of the gateway makes the emulator's watchdog disable the motor within 5
//! periods.
//!
//! One test at a time: each runs the gateway's loop and an emulator, two busy processes on a
//! two-core host.

mod common;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::*;
use serde_json::{json, Value};

static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// `target/debug/rig-emulator`, built with the workspace (it is the hw crate's binary).
fn emulator_bin() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let p = exe.parent().unwrap().parent().unwrap().join("rig-emulator");
    assert!(p.is_file(), "{} is missing: build the workspace (cargo test --workspace)", p.display());
    p
}

struct Emu {
    child: Child,
    lines: mpsc::Receiver<Value>,
    seen: Vec<Value>,
}

impl Emu {
    fn spawn(args: &[&str]) -> Self {
        let mut child =
            Command::new(emulator_bin()).args(args).stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(serde_json::from_str::<Value>(&line).expect("a JSON line")).is_err() {
                    break;
                }
            }
        });
        Self { child, lines: rx, seen: Vec::new() }
    }

    fn wait_for(&mut self, name: &str, secs: u64) -> Value {
        let deadline = Instant::now() + Duration::from_secs(secs);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let v = self.lines.recv_timeout(left).unwrap_or_else(|_| panic!("no {name:?} line; saw {:?}", self.seen));
            self.seen.push(v.clone());
            if v["event"] == name {
                return v;
            }
        }
    }
}

impl Drop for Emu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn rig(c: &reqwest::Client, base: &str, id: &str) -> Value {
    let (s, v) = get(c, &format!("{base}/api/v1/rigs")).await;
    assert_eq!(s, 200, "{v}");
    v.as_array().unwrap().iter().find(|r| r["id"] == id).cloned().unwrap_or_else(|| panic!("no rig {id} in {v}"))
}

async fn samples(c: &reqwest::Client, base: &str, id: i64) -> Vec<Value> {
    let (s, v) = get(c, &format!("{base}/api/v1/experiments/{id}/samples?format=json")).await;
    assert_eq!(s, 200, "{v}");
    v["samples"].as_array().unwrap().clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_and_serial_rigs_run_the_paper_experiment_close_to_the_simulation() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = temp_dir("hw-rigs");
    let mut udp = Emu::spawn(&["--udp", "127.0.0.1:0", "--lockstep", "--seed", "5"]);
    let addr = udp.wait_for("listening", 20)["udp"].as_str().unwrap().to_string();
    let pty = dir.join("arm2-tty");
    let mut ser = Emu::spawn(&["--pty", pty.to_str().unwrap(), "--lockstep", "--seed", "5"]);
    ser.wait_for("listening", 20);
    // Lockstep: a wake-up this shared host delays must not read as a silent node.
    let cfg = dir.join("gateway.toml");
    std::fs::write(
        &cfg,
        format!(
            "[[rigs]]\nid = \"sim\"\n\n[[rigs]]\nid = \"arm1\"\nkind = \"udp\"\nnode = \"{addr}\"\nsilence_ms = 50\n\n\
             [[rigs]]\nid = \"arm2\"\nkind = \"serial\"\ndevice = \"{}\"\nsilence_ms = 50\n",
            pty.display()
        ),
    )
    .unwrap();
    user_add(&dir, "admin", "admin");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    for id in ["arm1", "arm2"] {
        let r = poll("the node online", 30, || {
            let (c, base) = (c.clone(), gw.url.clone());
            async move {
                let r = rig(&c, &base, id).await;
                (r["link"]["online"] == true && r["state"] == "idle").then_some(r)
            }
        })
        .await;
        assert_eq!(r["backend"], "hardware", "{r}");
        assert_eq!(r["link"]["transport"], if id == "arm1" { "udp" } else { "serial" }, "{r}");
    }
    assert!(rig(&c, &gw.url, "sim").await.get("link").is_none());

    // The pure simulation of the same request, on the simulated rig.
    let sim = submit(&c, &gw.url, &json!({"rig": "sim", "seed": 5, "duration_s": 5})).await;
    let sim = wait_done(&c, &gw.url, sim).await;
    assert_eq!(sim["status"], "succeeded", "{sim}");
    let sm = &sim["metrics"];
    let sim_samples = samples(&c, &gw.url, sim["id"].as_i64().unwrap()).await;
    for id in ["arm1", "arm2"] {
        let job = submit(&c, &gw.url, &json!({"rig": id, "pacing": "realtime", "seed": 5, "duration_s": 5})).await;
        let done = wait_done(&c, &gw.url, job).await;
        assert_eq!(done["status"], "succeeded", "{id}: {done}");
        let m = &done["metrics"];
        let close = |k: &str, tol: f64| {
            let (a, b) = (m[k].as_f64().unwrap(), sm[k].as_f64().unwrap());
            assert!((a - b).abs() <= tol, "{id}: {k} {a} vs simulation {b} (tolerance {tol})");
        };
        // The stated tolerance (ARCHITECTURE.md, "The hardware path").
        close("overshoot_pct", 2.0);
        close("settling_time_s", 0.1);
        close("steady_state_error_m_rad", 2e-3);
        close("peak_gamma_c_nm", 0.03);
        // Not the peak voltage: one ADC step of noise on Gamma_c in the first tick is a
        // 0.8 V kick from the IRC, and the emulated arm's noise has run on while it idled.
        let hw = samples(&c, &gw.url, job).await;
        assert_eq!(hw.len(), 2500, "{id}");
        let rms = |k: &str| {
            let sq: f64 = hw
                .iter()
                .zip(&sim_samples)
                .map(|(a, b)| (a[k].as_f64().unwrap() - b[k].as_f64().unwrap()).powi(2))
                .sum();
            (sq / hw.len() as f64).sqrt()
        };
        assert!(rms("theta_m") < 2e-3, "{id}: theta_m differs by {} rad RMS", rms("theta_m"));
        assert!(rms("gamma_c") < 0.02, "{id}: gamma_c differs by {} N m RMS", rms("gamma_c"));
    }

    // A real arm runs realtime experiments only.
    let (s, v) = post(&c, &format!("{}/api/v1/experiments", gw.url), &json!({"rig": "arm1", "seed": 5})).await;
    assert_eq!(s, 422, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("pacing"), "{v}");

    let body = c.get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
    for line in ["rig_gateway_link_online{rig=\"arm1\"} 1", "rig_gateway_link_faults_total{rig=\"arm2\"} 0"] {
        assert!(body.contains(line), "{line} not in /metrics");
    }
    assert!(!body.contains("rig_gateway_link_online{rig=\"sim\"}"));
    let link = &rig(&c, &gw.url, "arm1").await["link"];
    assert!(link["frames"].as_u64().unwrap() > 2500, "{link}");
    assert_eq!(link["lost"], 0, "{link}");
    assert!(link["latency_p99_us"].as_u64().is_some(), "{link}");
    gw.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_of_the_gateway_makes_the_node_latch_safe_within_5_periods() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = temp_dir("hw-kill9");
    // Real time, the protocol's own watchdog: the node counts its own periods.
    let mut emu = Emu::spawn(&["--udp", "127.0.0.1:0", "--seed", "2"]);
    let addr = emu.wait_for("listening", 20)["udp"].as_str().unwrap().to_string();
    let cfg = dir.join("gateway.toml");
    std::fs::write(&cfg, format!("[[rigs]]\nid = \"arm1\"\nkind = \"udp\"\nnode = \"{addr}\"\nsilence_ms = 100\n"))
        .unwrap();
    user_add(&dir, "admin", "admin");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    poll("the node online", 30, || {
        let (c, base) = (c.clone(), gw.url.clone());
        async move { (rig(&c, &base, "arm1").await["state"] == "idle").then_some(()) }
    })
    .await;
    let job = submit(&c, &gw.url, &json!({"rig": "arm1", "pacing": "realtime", "duration_s": 60})).await;
    poll("the run started", 30, || {
        let (c, base) = (c.clone(), gw.url.clone());
        async move {
            let (_, v) = get(&c, &format!("{base}/api/v1/experiments/{job}")).await;
            (v["status"] == "running").then_some(())
        }
    })
    .await;
    let enabled = emu.wait_for("motor", 20);
    assert_eq!(enabled["motor"], "enabled", "{enabled}");
    assert!(!emu.seen.iter().any(|v| v["event"] == "watchdog"), "latched before the kill: {:?}", emu.seen);
    gw.kill9();
    let w = emu.wait_for("watchdog", 20);
    assert_eq!(w["motor"], "disabled", "{w}");
    assert_eq!(w["periods"], 5, "{w}");
    let (tick, last) = (w["tick"].as_u64().unwrap(), w["last_command_tick"].as_u64().unwrap());
    assert_eq!(tick - last, 5, "{w}");
    // And nothing drives the motor after that.
    while let Ok(v) = emu.lines.try_recv() {
        assert_ne!(v["motor"], "enabled", "{v}");
    }
}
