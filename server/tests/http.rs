//! The gateway as clients use it: the real binary on a loopback port, a real SQLite file.

use crate::common::*;
use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::runner::run_experiment;
use serde_json::{json, Value};

fn metrics_of(spec: &ExperimentSpec) -> Value {
    let r = run_experiment(spec).unwrap();
    serde_json::to_value(server::MetricsDto::from(r.metrics)).unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_papers_experiment_over_http_matches_the_headless_runner() {
    let dir = temp_dir("paper");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    for m in [0.0, 0.3] {
        let (s, v) = post(
            &c,
            &format!("{}/api/v1/experiments", gw.url),
            &json!({"rig": "sim", "payload": {"mass_kg": m}, "seed": 3}),
        )
        .await;
        assert_eq!(s, 202, "{v}");
        assert_eq!(v["status"], "queued");
        assert!(v["stability"]["eq23"]["holds"].as_bool().unwrap());
        let id = v["id"].as_i64().unwrap();
        let done = wait_done(&c, &gw.url, id).await;
        assert_eq!(done["status"], "succeeded", "{done}");
        assert_eq!(done["sample_count"], 2500);
        assert_eq!(done["progress"], 1.0);
        let spec = ExperimentSpec { payload: Payload::new(m), seed: 3, ..ExperimentSpec::default() };
        assert_eq!(done["metrics"], metrics_of(&spec), "M_P {m}: HTTP metrics == headless metrics");
        let hist: Vec<&str> =
            done["status_history"].as_array().unwrap().iter().map(|h| h["status"].as_str().unwrap()).collect();
        assert_eq!(hist, ["queued", "running", "succeeded"]);

        // The CSV export has every sample, bit for bit, and says how it was made.
        let csv = c.get(format!("{}/api/v1/experiments/{id}/samples?format=csv", gw.url)).send().await.unwrap();
        assert_eq!(csv.headers()["content-type"], "text/csv; charset=utf-8");
        let (meta, header, rows) = parse_csv(&csv.text().await.unwrap());
        assert_eq!(header, rt_core::sample::Sample::FIELDS);
        assert_eq!(rows.len(), 2500);
        for key in
            ["gains", "trajectory", "payload", "plant", "seed", "generator", "metrics", "digest", "model_version"]
        {
            assert!(meta.iter().any(|l| l.starts_with(&format!("{key}: "))), "metadata has {key}: {meta:?}");
        }
        // Without the comment lines: the column names, then the same rows.
        let bare = c.get(format!("{}/api/v1/experiments/{id}/samples?header=none", gw.url)).send().await.unwrap();
        let bare = bare.text().await.unwrap();
        assert_eq!(bare.lines().next().unwrap().split(',').collect::<Vec<_>>(), rt_core::sample::Sample::FIELDS);
        assert_eq!(bare.lines().count(), 2501);
        assert!(!bare.contains('#'));
        let headless = run_experiment(&spec).unwrap().samples;
        // Bit for bit, every field of every sample.
        for (row, s) in rows.iter().zip(&headless) {
            let want = [s.t, s.theta_t_ref, s.theta_m_ref, s.theta_m, s.theta_t, s.theta_t_est, s.gamma_c, s.voltage];
            let got: Vec<f64> = [0, 2, 3, 4, 5, 6, 7, 8].iter().map(|&i| row[i].parse::<f64>().unwrap()).collect();
            assert_eq!(got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), want.map(f64::to_bits), "sample {}", s.seq);
            assert_eq!((row[1].parse::<u64>().unwrap(), row[9].parse::<u32>().unwrap()), (s.seq, s.flags));
        }
        let j: Value = c
            .get(format!("{}/api/v1/experiments/{id}/samples?format=json", gw.url))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(j["samples"].as_array().unwrap().len(), 2500);
        assert_eq!(j["metadata"]["seed"], 3);
        assert_eq!(j["metadata"]["metrics"], done["metrics"]);
        assert_eq!(j["metadata"]["digest"], done["digest"]);
        assert!(done["digest"].as_str().unwrap().starts_with("sha256:"), "{done}");
    }
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn fifty_concurrent_submissions_all_complete() {
    let dir = temp_dir("fifty");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let subs = (0..50).map(|k| {
        let (c, url) = (c.clone(), gw.url.clone());
        async move {
            let mass = [0.0, 0.1, 0.2, 0.3][k % 4];
            let body =
                json!({"rig": "sim", "seed": k, "payload": {"mass_kg": mass}, "owner": format!("student{}", k % 5)});
            post(&c, &format!("{url}/api/v1/experiments"), &body).await
        }
    });
    let accepted = futures::future::join_all(subs).await;
    let ids: Vec<i64> = accepted
        .iter()
        .map(|(s, v)| {
            assert_eq!(*s, 202, "{v}");
            v["id"].as_i64().unwrap()
        })
        .collect();
    let mut unique = ids.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), 50);
    for id in &ids {
        let v = wait_done(&c, &gw.url, *id).await;
        assert_eq!(v["status"], "succeeded", "{v}");
        assert_eq!(v["sample_count"], 2500, "record of {id} complete");
    }
    // The stored rows agree with the counters.
    for id in ids.iter().step_by(7) {
        let text =
            c.get(format!("{}/api/v1/experiments/{id}/samples", gw.url)).send().await.unwrap().text().await.unwrap();
        let (_, _, rows) = parse_csv(&text);
        assert_eq!(rows.len(), 2500);
        assert!(rows.iter().enumerate().all(|(k, r)| r[1] == k.to_string()), "in order, no gap");
    }
    // Filters and cursor pagination walk all 50 exactly once.
    let mut seen = Vec::new();
    let mut cursor: Option<String> = None;
    loop {
        let q = match &cursor {
            Some(cur) => format!("{}/api/v1/experiments?limit=20&status=succeeded&cursor={cur}", gw.url),
            None => format!("{}/api/v1/experiments?limit=20&status=succeeded", gw.url),
        };
        let (s, page) = get(&c, &q).await;
        assert_eq!(s, 200);
        seen.extend(page["items"].as_array().unwrap().iter().map(|i| i["id"].as_i64().unwrap()));
        match page["next_cursor"].as_str() {
            Some(n) => cursor = Some(n.to_string()),
            None => break,
        }
    }
    seen.sort();
    assert_eq!(seen, unique);
    let (_, page) = get(&c, &format!("{}/api/v1/experiments?owner=student3&rig=sim", gw.url)).await;
    assert_eq!(page["items"].as_array().unwrap().len(), 10);
    let (_, page) = get(&c, &format!("{}/api/v1/experiments?since=2999-01-01", gw.url)).await;
    assert!(page["items"].as_array().unwrap().is_empty());
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn restart_keeps_everything_and_kill9_mid_run_gives_aborted_with_committed_samples() {
    let dir = temp_dir("restart");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let (_, v) = post(&c, &format!("{}/api/v1/experiments", gw.url), &json!({"rig": "sim", "seed": 11})).await;
    let first = v["id"].as_i64().unwrap();
    let before = wait_done(&c, &gw.url, first).await;
    assert!(gw.stop().success(), "clean exit on SIGTERM");

    let gw = Gateway::start(&dir);
    let (_, after) = get(&c, &format!("{}/api/v1/experiments/{first}", gw.url)).await;
    assert_eq!(after["metrics"], before["metrics"]);
    assert_eq!(after["sample_count"], 2500);

    // A 20 s realtime run, and one queued behind it; kill -9 once samples are committed.
    let long = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 20})).await;
    let queued = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 0.5})).await;
    let (_, q) = get(&c, &format!("{}/api/v1/experiments/{queued}", gw.url)).await;
    assert_eq!(q["queue_position"], 0);
    assert!(q["eta_s"].as_f64().unwrap() > 10.0, "{q}");
    poll("committed samples", 30, || {
        let (c, url) = (c.clone(), gw.url.clone());
        async move {
            let (_, v) = get(&c, &format!("{url}/api/v1/experiments/{long}")).await;
            (v["sample_count"].as_u64().unwrap_or(0) >= 1000).then_some(())
        }
    })
    .await;
    gw.kill9();

    let gw = Gateway::start(&dir);
    let (_, v) = get(&c, &format!("{}/api/v1/experiments/{long}", gw.url)).await;
    assert_eq!(v["status"], "aborted", "{v}");
    let kept = v["sample_count"].as_u64().unwrap();
    assert!((1000..10_000).contains(&kept), "{kept}");
    let text =
        c.get(format!("{}/api/v1/experiments/{long}/samples", gw.url)).send().await.unwrap().text().await.unwrap();
    assert_eq!(parse_csv(&text).2.len() as u64, kept, "every committed sample is still there");
    // The queue continues.
    let v = wait_done(&c, &gw.url, queued).await;
    assert_eq!(v["status"], "succeeded", "{v}");
    assert_eq!(v["sample_count"], 250);
    assert_eq!(v["timing"]["mode"], "realtime");

    // SIGTERM during a realtime run: stopped safely and recorded as aborted.
    let cut = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 30})).await;
    poll("running", 30, || {
        let (c, url) = (c.clone(), gw.url.clone());
        async move { (get(&c, &format!("{url}/api/v1/experiments/{cut}")).await.1["status"] == "running").then_some(()) }
    })
    .await;
    assert!(gw.stop().success());
    let gw = Gateway::start(&dir);
    let (_, v) = get(&c, &format!("{}/api/v1/experiments/{cut}", gw.url)).await;
    assert_eq!(v["status"], "aborted", "{v}");
    assert!(v["status_history"].as_array().unwrap().last().unwrap()["detail"].as_str().unwrap().contains("shut down"));
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_input_gets_a_problem_naming_the_field() {
    let dir = temp_dir("bad");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let url = format!("{}/api/v1/experiments", gw.url);
    let cases: Vec<(Value, u16, &str)> = vec![
        (json!({"rig": "nope"}), 422, "rig"),
        (json!({}), 422, "rig"),
        (json!({"rig": "sim", "payload": {"mass_kg": 0.5}}), 422, "payload.mass_kg"),
        (json!({"rig": "sim", "payload": {"mass_kg": -0.1}}), 422, "payload.mass_kg"),
        (json!({"rig": "sim", "gains": {"alpha": -1}}), 422, "gains.alpha"),
        (json!({"rig": "sim", "gains": {"alpha": "fast"}}), 422, "gains.alpha"),
        (json!({"rig": "sim", "gains": {"kc": 0}}), 422, "gains.kc"),
        (json!({"rig": "sim", "controller": "lqr"}), 422, "controller"),
        (json!({"rig": "sim", "plant": "real"}), 422, "plant"),
        (json!({"rig": "sim", "duration_s": 601}), 422, "duration_s"),
        (json!({"rig": "sim", "trajectory": {"kind": "bezier", "order": 2}}), 422, "trajectory.order"),
        (json!({"rig": "sim", "trajectory": {"kind": "spiral"}}), 422, "trajectory.kind"),
        (json!({"rig": "sim", "trajectory": {"kind": "step", "target_rad": 3}}), 422, "trajectory.target_rad"),
        (json!({"rig": "sim", "colour": "red"}), 422, "colour"),
        (json!({"rig": "sim", "owner": ""}), 422, "owner"),
        // An unstable design (PD gains beyond what 2 ms sampling allows) is refused ...
        (json!({"rig": "sim", "gains": {"kp": 9000, "kv": 200}}), 422, "gains"),
    ];
    for (body, status, field) in cases {
        let r = c.post(&url).json(&body).send().await.unwrap();
        assert_eq!(r.status().as_u16(), status, "{body}");
        assert_eq!(r.headers()["content-type"], "application/problem+json", "{body}");
        let p: Value = r.json().await.unwrap();
        assert_eq!(p["field"], field, "{body} -> {p}");
        assert_eq!(p["status"], status);
        assert!(p["detail"].as_str().unwrap().contains(field), "{p}");
    }
    // ... unless explicitly asked for on a simulated rig.
    let (s, v) = post(
        &c,
        &url,
        &json!({"rig": "sim", "gains": {"kp": 9000, "kv": 200}, "allow_unstable": true, "duration_s": 0.2}),
    )
    .await;
    assert_eq!(s, 202, "{v}");
    assert_eq!(v["stability"]["closed_loop"]["stable"], false);
    // Malformed JSON, wrong media type, oversized body.
    let r = c.post(&url).header("content-type", "application/json").body("{\"rig\": ").send().await.unwrap();
    assert_eq!(r.status(), 400);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let r = c.post(&url).header("content-type", "text/plain").body("{}").send().await.unwrap();
    assert_eq!(r.status(), 415);
    let big = format!("{{\"rig\": \"sim\", \"owner\": \"{}\"}}", "x".repeat(100_000));
    let r = c.post(&url).header("content-type", "application/json").body(big).send().await.unwrap();
    assert_eq!(r.status(), 413);
    // Unknown experiments and routes.
    for path in [
        "/api/v1/experiments/999999",
        "/api/v1/experiments/abc",
        "/api/v1/experiments/999999/samples",
        "/api/v1/nothing",
    ] {
        let r = c.get(format!("{}{path}", gw.url)).send().await.unwrap();
        assert_eq!(r.status(), 404, "{path}");
        assert_eq!(r.headers()["content-type"], "application/problem+json");
    }
    for (path, field) in [
        ("/api/v1/experiments/1?wait=100", "wait"),
        ("/api/v1/experiments/1/samples?format=xml", "format"),
        ("/api/v1/experiments?limit=0", "limit"),
        ("/api/v1/experiments?status=done", "status"),
        ("/api/v1/model?payload_kg=1", "payload_kg"),
        ("/api/v1/model?plant=real", "plant"),
        ("/api/v1/experiments?limit=abc", "limit"),
        ("/api/v1/experiments?since=2026-13-01", "since"),
        ("/api/v1/experiments?colour=red", "colour"),
        ("/api/v1/experiments/1?wait=soon", "wait"),
    ] {
        let r = c.get(format!("{}{path}", gw.url)).send().await.unwrap();
        assert_eq!(r.headers()["content-type"], "application/problem+json", "{path}");
        let (s, p) = (r.status().as_u16(), r.json::<Value>().await.unwrap());
        assert_eq!((s, p["field"].as_str()), (422, Some(field)), "{path}: {p}");
    }
    // An offset in a time filter is honoured, not refused.
    let (s, _) = get(&c, &format!("{}/api/v1/experiments?since=2026-12-13T08:00:00%2B01:00", gw.url)).await;
    assert_eq!(s, 200);
    // A method a route does not take: 405 as problem+json, with Allow.
    let r = c.patch(format!("{}/api/v1/experiments", gw.url)).send().await.unwrap();
    assert_eq!(r.status(), 405);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let allow = r.headers()["allow"].to_str().unwrap().to_string();
    assert!(allow.contains("GET") && allow.contains("POST"), "{allow}");
    let p: Value = r.json().await.unwrap();
    assert_eq!(p["status"], 405, "{p}");
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn health_says_ready_and_why_not() {
    let dir = temp_dir("health");
    // The database's writes fail with "read-only" while this file says so: the store's own
    // fault hook, so the check runs the same as root (CI) and as any user (file modes do not
    // stop root).
    let fault = dir.join("fault");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, format!("[storage]\nfault_injection_file = {:?}\n", fault.to_str().unwrap())).unwrap();
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    let (s, h) = get(&c, &format!("{}/api/v1/health", gw.url)).await;
    assert_eq!(s, 200, "{h}");
    assert_eq!((h["ready"].as_bool(), h["live"].as_bool()), (Some(true), Some(true)));
    assert_eq!(h["database"]["ok"], true);
    assert_eq!(h["rigs"][0]["id"], "sim");
    assert_eq!(h["rigs"][0]["ok"], true);
    assert_eq!(h["zenoh"]["mode"], "off");
    // The probe really writes: a database that refuses writes makes the gateway unready,
    // with the reason, and ready again once writes commit.
    std::fs::write(&fault, "read_only").unwrap();
    // The probe's verdict stands for 2 s (health is polled by anyone): the next one sees it.
    let h = poll("the probe to see the fault", 30, || {
        let (c, url) = (c.clone(), format!("{}/api/v1/health", gw.url));
        async move {
            let (s, h) = get(&c, &url).await;
            (s == 503).then_some(h)
        }
    })
    .await;
    assert_eq!(h["database"]["ok"], false, "{h}");
    assert_eq!(h["ready"], false, "{h}");
    assert_eq!(h["failing"], json!(["database", "storage"]), "{h}");
    std::fs::remove_file(&fault).unwrap();
    poll("the database to take writes again", 30, || {
        let (c, url) = (c.clone(), format!("{}/api/v1/health", gw.url));
        async move {
            let (s, h) = get(&c, &url).await;
            (s == 200 && h["database"]["ok"] == true).then_some(())
        }
    })
    .await;
    gw.stop();
}

/// SIGTERM stops the arm first: a `?wait=60` long-poll on the running realtime experiment is
/// answered with the experiment already `aborted` (the safe stop happened while the request
/// was pending, before HTTP drained), and one on a queued experiment is answered too.
#[tokio::test(flavor = "multi_thread")]
async fn sigterm_stops_the_arm_before_pending_long_polls_drain() {
    let dir = temp_dir("sigterm");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let exp = format!("{}/api/v1/experiments", gw.url);
    let running = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 120})).await;
    let queued = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 5})).await;
    poll("running", 30, || {
        let (c, url) = (c.clone(), exp.clone());
        async move { (get(&c, &format!("{url}/{running}")).await.1["status"] == "running").then_some(()) }
    })
    .await;
    let polls: Vec<_> = [running, queued]
        .into_iter()
        .map(|id| {
            let (c, url) = (c.clone(), format!("{exp}/{id}?wait=60"));
            tokio::spawn(async move { get(&c, &url).await })
        })
        .collect();
    // Both long-polls are in flight, waiting on the gateway (its gauge says so), before
    // the signal.
    poll("both long-polls waiting", 30, || {
        let (c, url) = (c.clone(), gw.url.clone());
        async move {
            let m = c.get(format!("{url}/metrics")).send().await.unwrap().text().await.unwrap();
            m.lines().any(|l| l == "rig_gateway_http_long_polls 2").then_some(())
        }
    })
    .await;
    let status = tokio::task::spawn_blocking(move || gw.stop()).await.unwrap();
    assert!(status.success(), "{status:?}");
    let mut answers = Vec::new();
    for p in polls {
        answers.push(p.await.unwrap());
    }
    assert_eq!(answers[0].0, 200, "{:?}", answers[0]);
    assert_eq!(answers[0].1["status"], "aborted", "the arm was stopped before HTTP drained: {}", answers[0].1);
    assert_eq!(answers[1].0, 200);
    assert_eq!(answers[1].1["status"], "queued", "a queued run stays queued for the next start");
}

#[tokio::test(flavor = "multi_thread")]
async fn rigs_estop_clear_fault_payload_and_cancel() {
    let dir = temp_dir("rigs");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let (s, rigs) = get(&c, &format!("{}/api/v1/rigs", gw.url)).await;
    assert_eq!(s, 200);
    assert_eq!(rigs[0]["id"], "sim");
    assert_eq!(rigs[0]["state"], "idle");
    let exp = format!("{}/api/v1/experiments", gw.url);

    // Cancel a running realtime experiment: it stops safely, recorded as cancelled.
    let (_, v) = post(&c, &exp, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 30})).await;
    let id = v["id"].as_i64().unwrap();
    let (_, v2) = post(&c, &exp, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 1})).await;
    let behind = v2["id"].as_i64().unwrap();
    let r = c.post(format!("{exp}/{behind}/cancel")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["status"], "cancelled", "queued -> cancelled");
    poll("running", 30, || {
        let (c, url) = (c.clone(), exp.clone());
        async move { (get(&c, &format!("{url}/{id}")).await.1["status"] == "running").then_some(()) }
    })
    .await;
    // DELETE removes records, and only finished ones: a running one must be cancelled first.
    let r = c.delete(format!("{exp}/{id}")).send().await.unwrap();
    assert_eq!(r.status(), 409, "running: cancel first");
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let v: Value = c.post(format!("{exp}/{id}/cancel")).send().await.unwrap().json().await.unwrap();
    assert_eq!(v["status"], "cancelled", "{v}");
    let r = c.post(format!("{exp}/{id}/cancel")).send().await.unwrap();
    assert_eq!(r.status(), 409, "already ended");
    let r = c.delete(format!("{exp}/{behind}")).send().await.unwrap();
    assert_eq!(r.status(), 204, "a finished record is removed");
    assert_eq!(get(&c, &format!("{exp}/{behind}")).await.0, 404);
    let r = c.get(format!("{exp}/{behind}/samples")).send().await.unwrap();
    assert_eq!(r.status(), 404, "its samples are gone too");

    // A realtime job must use the mounted payload.
    let (s, p) = post(&c, &exp, &json!({"rig": "sim", "pacing": "realtime", "payload": {"mass_kg": 0.3}})).await;
    assert_eq!(s, 409, "{p}");
    // The payload changes only once the cancelled run's safe stop is over (409 until then).
    poll("idle rig", 10, || {
        let (c, url) = (c.clone(), gw.url.clone());
        async move { (get(&c, &format!("{url}/api/v1/rigs")).await.1[0]["state"] == "idle").then_some(()) }
    })
    .await;
    let r = c.put(format!("{}/api/v1/rigs/sim/payload", gw.url)).json(&json!({"mass_kg": 0.3})).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["mounted_payload"]["mass_kg"], 0.3);
    let (s, v) =
        post(&c, &exp, &json!({"rig": "sim", "pacing": "realtime", "payload": {"mass_kg": 0.3}, "duration_s": 0.5}))
            .await;
    assert_eq!(s, 202, "{v}");
    assert_eq!(wait_done(&c, &gw.url, v["id"].as_i64().unwrap()).await["status"], "succeeded");

    // E-stop: the rig faults, refuses to run, and is usable again once cleared.
    let r = c.post(format!("{}/api/v1/rigs/sim/estop", gw.url)).send().await.unwrap();
    assert_eq!(r.status(), 202);
    let rig = poll("faulted", 10, || {
        let c = c.clone();
        let url = gw.url.clone();
        async move {
            let (_, r) = get(&c, &format!("{url}/api/v1/rigs")).await;
            (r[0]["state"] == "faulted").then(|| r[0].clone())
        }
    })
    .await;
    assert_eq!(rig["fault"]["cause"], "e-stop");
    let (_, v) =
        post(&c, &exp, &json!({"rig": "sim", "pacing": "realtime", "payload": {"mass_kg": 0.3}, "duration_s": 0.5}))
            .await;
    let v = wait_done(&c, &gw.url, v["id"].as_i64().unwrap()).await;
    assert_eq!(v["status"], "failed");
    assert!(v["error"].as_str().unwrap().contains("fault is latched"), "{v}");
    let r = c.post(format!("{}/api/v1/rigs/sim/clear-fault", gw.url)).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let r = c.post(format!("{}/api/v1/rigs/sim/clear-fault", gw.url)).send().await.unwrap();
    assert_eq!(r.status(), 409, "nothing left to clear");
    let r = c.post(format!("{}/api/v1/rigs/nope/estop", gw.url)).send().await.unwrap();
    assert_eq!(r.status(), 404);
    let (_, v) =
        post(&c, &exp, &json!({"rig": "sim", "pacing": "realtime", "payload": {"mass_kg": 0.3}, "duration_s": 0.5}))
            .await;
    assert_eq!(wait_done(&c, &gw.url, v["id"].as_i64().unwrap()).await["status"], "succeeded");
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn analysis_endpoints_and_openapi() {
    let dir = temp_dir("analysis");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let (s, m) = get(&c, &format!("{}/api/v1/model?plant=table1&payload_kg=0.3", gw.url)).await;
    assert_eq!(s, 200);
    let modes = m["modes"].as_array().unwrap();
    assert_eq!(modes.len(), 4);
    assert!(modes[0]["frequency_hz"].as_f64().unwrap() < 0.6 && modes[0]["residue"].as_f64().unwrap() > 0.0);
    let (s, st) = post(&c, &format!("{}/api/v1/analysis/stability", gw.url), &json!({"gains": {"alpha": 0.01}})).await;
    assert_eq!(s, 200, "{st}");
    let iv = st["eq23"]["alpha_interval"].as_array().unwrap();
    assert!((iv[0].as_f64().unwrap() - 0.0012).abs() < 5e-5 && (iv[1].as_f64().unwrap() - 0.056).abs() < 5e-4);
    assert_eq!(st["closed_loop"]["stable"], true);
    assert_eq!(st["closed_loop"]["sweep"].as_array().unwrap().len(), 7);
    assert!(st["closed_loop"]["poles"].as_array().unwrap().iter().all(|p| p["re"].as_f64().unwrap() < 0.0));
    let (s, f) = post(&c, &format!("{}/api/v1/analysis/frf", gw.url), &json!({"plant": "eq24", "points": 100})).await;
    assert_eq!(s, 200, "{f}");
    assert_eq!(f["frequency_hz"].as_array().unwrap().len(), 100);
    assert_eq!(f["open_loop_db"].as_array().unwrap().len(), 100);
    let att = f["attenuation_db"].as_array().unwrap();
    assert!(att[0].as_f64().unwrap() > 10.0 && att[1].as_f64().unwrap() > 10.0, "{att:?}");
    let (s, p) = post(&c, &format!("{}/api/v1/analysis/frf", gw.url), &json!({"f_max_hz": 500})).await;
    assert_eq!((s, p["field"].as_str()), (422, Some("f_max_hz")));
    let (s, p) = post(&c, &format!("{}/api/v1/analysis/stability", gw.url), &json!({"gains": {"beta": 0}})).await;
    assert_eq!((s, p["field"].as_str()), (422, Some("gains.beta")));

    let (s, api) = get(&c, &format!("{}/api/v1/openapi.json", gw.url)).await;
    assert_eq!(s, 200);
    for path in [
        "/api/v1/experiments",
        "/api/v1/experiments/{id}",
        "/api/v1/experiments/{id}/samples",
        "/api/v1/model",
        "/api/v1/analysis/stability",
        "/api/v1/analysis/frf",
        "/api/v1/rigs",
        "/api/v1/rigs/{id}/estop",
    ] {
        assert!(api["paths"][path].is_object(), "{path} documented");
    }
    let req = &api["components"]["schemas"]["ExperimentRequest"];
    assert_eq!(req["required"], json!(["rig"]), "only rig is required: {req}");
    gw.stop();
}

#[test]
fn cli_run_prints_the_headless_metrics_and_writes_the_csv() {
    let dir = temp_dir("cli");
    let out = dir.join("result.csv");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
        .args(["run", "--payload-kg", "0.3", "--controller", "irc", "--seed", "4", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m: Value = serde_json::from_slice(&o.stdout).unwrap();
    let spec = ExperimentSpec { payload: Payload::new(0.3), seed: 4, ..ExperimentSpec::default() };
    assert_eq!(m, metrics_of(&spec));
    let (meta, _, rows) = parse_csv(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(rows.len(), 2500);
    assert!(meta.iter().any(|l| l == "seed: 4"));
    // The metadata carries the metrics and the digest a gateway's record of this run has.
    // Strings are written bare, everything else as JSON.
    let line = |k: &str| {
        meta.iter().find_map(|l| l.strip_prefix(&format!("{k}: "))).unwrap_or_else(|| panic!("{k} in {meta:?}"))
    };
    assert_eq!(serde_json::from_str::<Value>(line("metrics")).unwrap(), m);
    let mut d = server::SamplesDigest::default();
    d.update(&run_experiment(&spec).unwrap().samples);
    assert_eq!(line("digest"), d.finish());
    assert_eq!(line("model_version"), rt_core::MODEL_VERSION);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
        .args(["run", "--payload-kg", "2"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("payload.mass_kg"));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
        .args(["run", "--gains-json", "{\"alpha\": -1}"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

#[tokio::test(flavor = "multi_thread")]
async fn cli_submit_waits_and_sets_the_exit_code() {
    let dir = temp_dir("submit");
    let gw = Gateway::start(&dir);
    let bin = env!("CARGO_BIN_EXE_rig-gateway");
    let o = std::process::Command::new(bin)
        .args(["submit", "--url", &gw.url, "--token", &gw.token, "--wait", "--duration-s", "2", "--out"])
        .arg(dir.join("s.csv"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["status"], "succeeded");
    assert_eq!(parse_csv(&std::fs::read_to_string(dir.join("s.csv")).unwrap()).2.len(), 1000);
    // Refused at submission -> non-zero.
    let o = std::process::Command::new(bin)
        .args(["submit", "--url", &gw.url, "--token", &gw.token, "--wait", "--payload-kg", "0.9"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    // Accepted but failed -> non-zero: an e-stopped rig refuses a realtime job.
    let estop = gw.client().post(format!("{}/api/v1/rigs/sim/estop", gw.url)).send().await.unwrap();
    assert_eq!(estop.status(), 202);
    let o = std::process::Command::new(bin)
        .args([
            "submit",
            "--url",
            &gw.url,
            "--token",
            &gw.token,
            "--wait",
            "--pacing",
            "realtime",
            "--duration-s",
            "0.2",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    gw.stop();
}

/// `POST /api/v1/experiments?wait=S` (what a CI job wants): one request runs the job and
/// answers 201 with its ended record, metrics and digest as the headless runner makes them,
/// equal to the record read after; a bad `wait` is refused before anything is queued; with
/// `wait=0` a realtime run comes back as it is; each submission's audit entry names its
/// record.
#[tokio::test(flavor = "multi_thread")]
async fn a_submission_that_waits_answers_with_its_ended_record() {
    let dir = temp_dir("post-wait");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let u = |p: &str| format!("{}{p}", gw.url);
    for bad in ["61", "-1", "soon"] {
        let r = c.post(u(&format!("/api/v1/experiments?wait={bad}"))).json(&json!({"rig": "sim"})).send().await;
        let r = r.unwrap();
        let s = r.status().as_u16();
        assert_eq!(r.headers()["content-type"], "application/problem+json", "wait={bad}");
        let v: Value = r.json().await.unwrap();
        assert!(s == 400 || s == 422, "wait={bad}: {s} {v}");
        assert!(v["detail"].as_str().unwrap().contains("wait"), "wait={bad}: names the field: {v}");
    }
    let (_, page) = get(&c, &u("/api/v1/experiments")).await;
    assert_eq!(page["items"], json!([]), "a refused wait queued nothing: {page}");

    let mut ids = Vec::new();
    for seed in [1u64, 7, 11] {
        let r = c
            .post(u("/api/v1/experiments?wait=30"))
            .json(&json!({"rig": "sim", "duration_s": 2, "seed": seed}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201, "seed {seed}");
        let loc = r.headers()["location"].to_str().unwrap().to_string();
        let v: Value = r.json().await.unwrap();
        assert_eq!(v["status"], "succeeded", "seed {seed}: {v}");
        let id = v["id"].as_i64().unwrap();
        assert_eq!(loc, format!("/api/v1/experiments/{id}"));
        let spec = ExperimentSpec { duration_s: 2.0, seed, ..ExperimentSpec::default() };
        assert_eq!(v["metrics"], metrics_of(&spec), "seed {seed}: the metrics are the headless runner's");
        let mut d = server::SamplesDigest::default();
        d.update(&run_experiment(&spec).unwrap().samples);
        assert_eq!(v["digest"], d.finish(), "seed {seed}: the digest is of the headless runner's samples");
        assert_eq!(v["model_version"], rt_core::MODEL_VERSION);
        let (s, again) = get(&c, &u(&loc)).await;
        assert_eq!(s, 200);
        assert_eq!(again, v, "seed {seed}: the answer is the record as stored");
        ids.push(id);
    }

    // wait=0: the record as it is (a realtime run takes its time).
    let r = c
        .post(u("/api/v1/experiments?wait=0"))
        .json(&json!({"rig": "sim", "pacing": "realtime", "duration_s": 1}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let v: Value = r.json().await.unwrap();
    assert!(["queued", "running"].contains(&v["status"].as_str().unwrap()), "{v}");
    assert!(v.get("digest").is_none(), "no digest before the end: {v}");
    let id = v["id"].as_i64().unwrap();
    assert_eq!(wait_done(&c, &gw.url, id).await["status"], "succeeded");
    ids.push(id);

    // The audit entries, stored with each record, name the record's own id.
    let (_, log) = get(&c, &u("/api/v1/audit")).await;
    let targets: Vec<&str> = log
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["action"] == "experiment.submit")
        .map(|e| e["target"].as_str().unwrap())
        .collect();
    for id in ids {
        let want = format!("experiment {id} on sim");
        assert_eq!(targets.iter().filter(|t| **t == want).count(), 1, "{want} once in {targets:?}");
    }
    gw.stop();
}
