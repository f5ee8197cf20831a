//! Real rigs (kinds "udp" and "serial") against the real binaries: the gateway with the
//! `rig-emulator` behind UDP and behind a pseudo-terminal. The paper's experiment over HTTP
//! on each gives metrics close to the pure simulation of the same request; a batch job on a
//! real rig is refused naming the field; the link shows in `GET /api/v1/rigs` and `/metrics`;
//! and kill -9 of the gateway makes the emulator's watchdog disable the motor within 5
//! periods.
//!
//! One test at a time: each runs the gateway's loop and an emulator, two busy processes on a
//! two-core host.

use crate::common::emu::Emu;
use crate::common::*;
use serde_json::{json, Value};

static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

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
        // The steady-state error is itself about 2.4e-3 rad (1.5 encoder counts); it differed
        // by 1e-5 to 1e-4 rad in real time here (2026-12-21): a fifth of its own size bounds it.
        let sse = sm["steady_state_error_m_rad"].as_f64().unwrap();
        close("steady_state_error_m_rad", 0.2 * sse.abs().max(1e-4));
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

        // The digital twin: the same request simulated, stored beside the measurement.
        let twin = &done["twin"];
        assert_eq!((twin["mode"].as_str(), twin["samples"].as_u64()), (Some("open-loop"), Some(2500)), "{twin}");
        assert_eq!(m["twin_error"], twin["error"], "the metrics carry the twin's error");
        let e = &twin["error"];
        assert_eq!(e["samples"], 2500, "{e}");
        assert!(e["theta_m_rms_rad"].as_f64().unwrap() < 2e-3, "{id}: {e}");
        assert!(e["gamma_c_rms_nm"].as_f64().unwrap() < 0.02, "{id}: {e}");
        assert!(e["overshoot_delta_pct"].as_f64().unwrap().abs() <= 2.0, "{id}: {e}");
        // The twin is the simulation of the request, shifted to where the joint started;
        // the export carries it tick by tick, and its error is what the export shows.
        let offset = twin["offset_rad"].as_f64().unwrap();
        let mut sq = 0.0;
        for ((h, s), i) in hw.iter().zip(&sim_samples).zip(0..) {
            let t = &h["twin"];
            let f = |v: &Value, k: &str| v[k].as_f64().unwrap();
            assert!((f(t, "theta_m") - (f(s, "theta_m") + offset)).abs() < 1e-12, "{id} tick {i}: {t} vs {s}");
            assert_eq!(f(t, "gamma_c"), f(s, "gamma_c"), "{id} tick {i}");
            sq += (f(h, "theta_m") - f(t, "theta_m")).powi(2);
        }
        let rms_twin = (sq / hw.len() as f64).sqrt();
        assert!((rms_twin - e["theta_m_rms_rad"].as_f64().unwrap()).abs() < 1e-9, "{rms_twin} vs {e}");
        let csv = c.get(format!("{}/api/v1/experiments/{job}/samples", gw.url)).send().await.unwrap();
        let (_, cols, rows) = parse_csv(&csv.text().await.unwrap());
        assert_eq!(&cols[10..], ["twin_theta_m", "twin_theta_t", "twin_theta_t_est", "twin_gamma_c", "twin_voltage"]);
        assert_eq!(rows.len(), 2500);
        assert!(rows.iter().all(|r| r.len() == 15 && !r[10].is_empty()), "every row has the twin");
    }
    // A simulated rig's record has no twin, and its export no twin columns.
    assert!(sim.get("twin").is_none() && sm.get("twin_error").is_none(), "{sim}");
    assert!(sim_samples.iter().all(|s| s.get("twin").is_none()));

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
    // The protocol's own watchdog: the node counts its own periods. In lockstep the node
    // ticks on each command (waiting up to 20 ms for it), so a host stall under about 100 ms
    // (5 of those waits) does not latch it during the run; once the gateway is gone it ticks
    // on its own and counts. What is checked is the count (5 periods), not the latency.
    let mut emu = Emu::spawn(&["--udp", "127.0.0.1:0", "--seed", "2", "--lockstep"]);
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
    // The watchdog that counts is the one after the motor was enabled for the run.
    let (_, v) = get(&c, &format!("{}/api/v1/experiments/{job}", gw.url)).await;
    assert_eq!(v["status"], "running", "the run was driving the arm when it was killed: {v}");
    gw.kill9();
    let w = emu.wait_for("watchdog", 20);
    assert!(
        w["last_command_tick"].as_u64() >= enabled["tick"].as_u64(),
        "the watchdog came before the run enabled the motor: {w} {enabled}"
    );
    assert_eq!(w["motor"], "disabled", "{w}");
    assert_eq!(w["periods"], 5, "{w}");
    let (tick, last) = (w["tick"].as_u64().unwrap(), w["last_command_tick"].as_u64().unwrap());
    assert_eq!(tick - last, 5, "{w}");
    // And nothing drives the motor after that: up to the emulator's last line (at a stop), no
    // line after the latch enables the motor or clears the latch. The same scan over the
    // lines before the latch finds the run's "enabled" (so it would see one after it).
    let latched_at = emu.seen.len();
    // SAFETY: kill(2) on our own child, the emulator.
    unsafe { libc::kill(emu.id() as i32, libc::SIGTERM) };
    let exit = emu.wait_for("exit", 20);
    assert!(exit["counters"]["ticks"].as_u64().unwrap() >= tick, "the node stopped before the latch: {exit}");
    let drives = |v: &Value| v["motor"] == "enabled" || v["event"] == "cleared";
    assert!(emu.seen[..latched_at].iter().any(drives), "the scan misses the run's enable: {:?}", emu.seen);
    let after: Vec<&Value> = emu.seen[latched_at..].iter().filter(|v| drives(v)).collect();
    assert!(after.is_empty(), "driven after the latch: {after:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn when_the_rig_faults_in_a_booked_slot_its_holder_carries_on_with_the_twin() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = temp_dir("hw-twin");
    // The node goes silent 1 s after the run starts: a safety trip.
    let mut emu = Emu::spawn(&["--udp", "127.0.0.1:0", "--lockstep", "--seed", "5", "--faults", "silence_at_s=1"]);
    let addr = emu.wait_for("listening", 20)["udp"].as_str().unwrap().to_string();
    let cfg = dir.join("gateway.toml");
    std::fs::write(
        &cfg,
        format!(
            "[[rigs]]\nid = \"sim\"\n\n[[rigs]]\nid = \"arm1\"\nkind = \"udp\"\nnode = \"{addr}\"\nsilence_ms = 50\n"
        ),
    )
    .unwrap();
    user_add(&dir, "admin", "admin");
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    user_add(&dir, "iris", "instructor");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let (ada, bob, iris) = (
        client_with(&token_for(&dir, "ada")),
        client_with(&token_for(&dir, "bob")),
        client_with(&token_for(&dir, "iris")),
    );
    let u = |p: &str| format!("{}{p}", gw.url);
    poll("the node online", 30, || {
        let (c, base) = (ada.clone(), gw.url.clone());
        async move { (rig(&c, &base, "arm1").await["state"] == "idle").then_some(()) }
    })
    .await;
    let now = jiff::Timestamp::now();
    let at = |s: i64| (now + jiff::SignedDuration::from_secs(s)).to_string();
    let (s, slot) =
        post(&iris, &u("/api/v1/bookings"), &json!({"rig": "arm1", "start": at(0), "end": at(600), "user": "ada"}))
            .await;
    assert_eq!(s, 201, "{slot}");
    poll("ada's slot to begin", 10, || {
        let (c, base) = (ada.clone(), gw.url.clone());
        async move { (rig(&c, &base, "arm1").await["lease"]["state"] == "booked").then_some(()) }
    })
    .await;

    let req = json!({"rig": "arm1", "pacing": "realtime", "seed": 5, "duration_s": 3});
    let job = submit(&ada, &gw.url, &req).await;
    let done = wait_done(&ada, &gw.url, job).await;
    assert_eq!(done["status"], "failed", "{done}");
    assert!(done["error"].as_str().unwrap().contains("silent"), "{done}");
    // The twin covers what was recorded before the fault.
    let twin = &done["twin"];
    let n = done["sample_count"].as_u64().unwrap();
    assert!(n > 0 && n < 1500, "{done}");
    assert_eq!((twin["samples"].as_u64(), twin["error"]["samples"].as_u64()), (Some(n), Some(n)), "{twin}");
    assert!(twin["error"]["theta_m_rms_rad"].as_f64().unwrap() < 2e-3, "{twin}");

    // Others may not carry on with ada's record, nor use the rig's twin during her slot.
    let (s, v) = post(&bob, &u(&format!("/api/v1/experiments/{job}/twin")), &json!(null)).await;
    assert_eq!(s, 403, "{v}");
    let (s, v) = post(&bob, &u("/api/v1/experiments"), &json!({"rig": "arm1", "twin": true})).await;
    assert_eq!(s, 403, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("booked by another user"), "{v}");
    // Bad twin requests name the field.
    let (s, v) = post(&ada, &u("/api/v1/experiments"), &json!({"rig": "sim", "twin": true})).await;
    assert_eq!((s, v["field"].as_str()), (422, Some("twin")), "{v}");
    let (s, v) =
        post(&ada, &u("/api/v1/experiments"), &json!({"rig": "arm1", "twin": true, "pacing": "realtime"})).await;
    assert_eq!((s, v["field"].as_str()), (422, Some("pacing")), "{v}");

    // One request: the holder carries on with the twin.
    let r = ada.post(u(&format!("/api/v1/experiments/{job}/twin"))).send().await.unwrap();
    assert_eq!(r.status(), 202);
    let loc = r.headers()["location"].to_str().unwrap().to_string();
    let acc: Value = r.json().await.unwrap();
    assert_eq!(acc["continues"], job, "{acc}");
    let id = acc["id"].as_i64().unwrap();
    assert_eq!(loc, format!("/api/v1/experiments/{id}"));
    let run = wait_done(&ada, &gw.url, id).await;
    assert_eq!(run["status"], "succeeded", "{run}");
    assert_eq!((run["rig"].as_str(), run["owner"].as_str()), (Some("arm1"), Some("ada")), "{run}");
    assert_eq!((run["request"]["twin"].as_bool(), run["request"]["pacing"].as_str()), (Some(true), Some("batch")));
    assert_eq!(run["sample_count"], 1500, "the whole run, not just what the rig recorded");
    let note = run["status_history"][0]["detail"].as_str().unwrap_or_default();
    assert!(note.contains(&format!("carries on from experiment {job}")) && note.contains("silent"), "{note}");
    // It is the simulation of the same request: the same metrics as on the sim rig.
    let sim = submit(&ada, &gw.url, &json!({"rig": "sim", "seed": 5, "duration_s": 3})).await;
    let sim = wait_done(&ada, &gw.url, sim).await;
    assert_eq!(run["metrics"], sim["metrics"], "{run}\n{sim}");
    // Carrying on from a twin run, or from a simulated rig's record, is refused.
    for from in [id, sim["id"].as_i64().unwrap()] {
        let (s, v) = post(&ada, &u(&format!("/api/v1/experiments/{from}/twin")), &json!(null)).await;
        assert_eq!(s, 409, "{v}");
    }
    let (_, log) = get(&gw.client(), &u("/api/v1/audit?limit=100")).await;
    assert!(log.as_array().unwrap().iter().any(|e| e["action"] == "experiment.twin"), "{log}");
    drop(emu);
    gw.stop();
}

/// The identification experiment on the hardware path (issue 26): the design for the rig
/// behind UDP (the emulator: its noise and quantisation, no tip sensor used), shortened to
/// five periods of 10 s for the test's time, run in real time, and identified: the first three
/// modes within 2 % of the arm the emulator runs, each with its intervals and the verdict.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_identification_experiment_identifies_the_arm_over_udp() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = temp_dir("hw-identify");
    let mut udp = Emu::spawn(&["--udp", "127.0.0.1:0", "--lockstep", "--seed", "7"]);
    let addr = udp.wait_for("listening", 20)["udp"].as_str().unwrap().to_string();
    let cfg = dir.join("gateway.toml");
    std::fs::write(&cfg, format!("[[rigs]]\nid = \"arm1\"\nkind = \"udp\"\nnode = \"{addr}\"\nsilence_ms = 50\n"))
        .unwrap();
    user_add(&dir, "admin", "admin");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    let u = |p: &str| format!("{}{p}", gw.url);
    poll("the node online", 30, || {
        let (c, base) = (c.clone(), gw.url.clone());
        async move { (rig(&c, &base, "arm1").await["state"] == "idle").then_some(()) }
    })
    .await;
    let (s, d) = post(
        &c,
        &u("/api/v1/analysis/identification-design"),
        &json!({"rig": "arm1", "pacing": "realtime", "quality": "quick", "seed": 7}),
    )
    .await;
    assert_eq!(s, 200, "{d}");
    let mut req = d["request"].clone();
    req["trajectory"]["period_s"] = json!(10.0);
    req["trajectory"]["settle_s"] = json!(10.0);
    req["duration_s"] = json!(60.0);
    let job = submit(&c, &gw.url, &req).await;
    let done = wait_done(&c, &gw.url, job).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    let (s, m) = post(&c, &u("/api/v1/analysis/identify"), &json!({"experiment": job})).await;
    assert_eq!(s, 201, "{m}");
    assert_eq!(m["estimator"], "periodic", "{m}");
    assert_eq!(m["periods"], 5, "{m}");
    let (_, truth) = get(&c, &u("/api/v1/model?payload_kg=0")).await;
    let fitted = m["modes"].as_array().unwrap();
    assert!(fitted.len() >= 3, "{m}");
    for (i, t) in truth["modes"].as_array().unwrap().iter().take(3).enumerate() {
        let tf = t["frequency_hz"].as_f64().unwrap();
        let f = fitted
            .iter()
            .min_by(|a, b| {
                let d = |x: &Value| (x["frequency_hz"].as_f64().unwrap() - tf).abs();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let ff = f["frequency_hz"].as_f64().unwrap();
        eprintln!(
            "mode {}: {ff} Hz vs {tf} Hz, ci {}, zeta {} vs {}",
            i + 1,
            f["frequency_ci_hz"],
            f["damping_ratio"],
            t["damping_ratio"]
        );
        assert!((ff - tf).abs() / tf < 0.02, "mode {}: {f} vs {t}", i + 1);
        assert!(f["frequency_ci_hz"].is_array() && f["damping_ci"].is_array(), "{f}");
    }
    // The verdict is stated either way, with words for every reason.
    assert!(m["reliable"].is_boolean(), "{m}");
    for r in m["reasons"].as_array().unwrap() {
        assert!(!r["message"].as_str().unwrap().is_empty() && !r["advice"].as_str().unwrap().is_empty(), "{r}");
    }
    eprintln!("over UDP: reliable {}, reasons {}", m["reliable"], m["reasons"]);
    gw.stop();
}
