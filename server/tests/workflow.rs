//! The paper's workflow on stored records, against the real binary: the FRF of a noise
//! experiment (Fig. 5), the arm identified from it (Eq. 24's form) at 0 and 0.3 kg against the
//! model the simulation runs, and the refusals that say what is wrong with a record.

use crate::common::*;
use serde_json::{json, Value};

fn noise(mass: f64) -> Value {
    json!({"rig": "sim", "controller": "pd", "duration_s": 120, "payload": {"mass_kg": mass},
        "trajectory": {"kind": "noise", "rms_rad": 0.02, "f_lo_hz": 0.3, "f_hi_hz": 25}})
}

#[tokio::test(flavor = "multi_thread")]
async fn a_noise_record_gives_its_frf_and_the_arm_identified_from_it() {
    let dir = temp_dir("workflow");
    user_add(&dir, "admin", "admin");
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    let gw = Gateway::start(&dir);
    let (ada, bob) = (client_with(&token_for(&dir, "ada")), client_with(&token_for(&dir, "bob")));
    let u = |p: &str| format!("{}{p}", gw.url);

    for mass in [0.0, 0.3] {
        let id = submit(&ada, &gw.url, &noise(mass)).await;
        assert_eq!(wait_done(&ada, &gw.url, id).await["status"], "succeeded");
        let (s, f) = get(&ada, &u(&format!("/api/v1/experiments/{id}/frf"))).await;
        assert_eq!(s, 200, "{f}");
        assert_eq!((f["input"].as_str(), f["output"].as_str()), (Some("theta_m"), Some("gamma_c")));
        assert_eq!(
            (f["nperseg"].as_u64(), f["window"].as_str(), f["overlap"].as_f64()),
            (Some(8192), Some("hann"), Some(0.5))
        );
        assert_eq!(f["segments"], 13, "60 000 samples in half-overlapping segments of 8192");
        let n = f["frequency_hz"].as_array().unwrap().len();
        assert_eq!(n, 4097);
        for k in ["magnitude_db", "phase_deg", "coherence"] {
            assert_eq!(f[k].as_array().unwrap().len(), n, "{k}");
        }
        // Inside the excited band the estimate is coherent.
        let coh: Vec<f64> = f["coherence"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let freq: Vec<f64> = f["frequency_hz"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let band: Vec<f64> = freq.iter().zip(&coh).filter(|(f, _)| (2.0..20.0).contains(*f)).map(|(_, c)| *c).collect();
        let mean = band.iter().sum::<f64>() / band.len() as f64;
        assert!(mean > 0.6, "mean coherence in 2-20 Hz {mean}");

        let (s, m) = post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": id, "modes": 3})).await;
        assert_eq!(s, 201, "{m}");
        let (_, truth) = get(&ada, &u(&format!("/api/v1/model?payload_kg={mass}"))).await;
        for (i, (a, b)) in m["modes"].as_array().unwrap().iter().zip(truth["modes"].as_array().unwrap()).enumerate() {
            let rel =
                |k: &str, l: &str| (a[k].as_f64().unwrap() - b[l].as_f64().unwrap()).abs() / b[l].as_f64().unwrap();
            assert!(rel("frequency_hz", "frequency_hz") < 0.02, "M_P {mass} mode {}: {a} vs {b}", i + 1);
            assert!(rel("residue", "residue") < 0.15, "M_P {mass} mode {}: {a} vs {b}", i + 1);
            let c = a["confidence"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&c), "{a}");
        }
        assert_eq!(m["payload"]["mass_kg"], mass);
        assert!(m["fit_error"].as_f64().unwrap() < 0.5, "{m}");
        assert_eq!((m["band_hz"][0].as_f64(), m["band_hz"][1].as_f64()), (Some(0.3), Some(25.0)), "the record's band");
        // Stored: its owner reads it back; another student may not.
        let mid = m["id"].as_i64().unwrap();
        let (s, back) = get(&ada, &u(&format!("/api/v1/models/{mid}"))).await;
        assert_eq!((s, &back), (200, &m));
        assert_eq!(get(&bob, &u(&format!("/api/v1/models/{mid}"))).await.0, 403);
        assert_eq!(get(&bob, &u(&format!("/api/v1/experiments/{id}/frf"))).await.0, 403);
    }

    // Records that cannot give an FRF say why.
    let idle = submit(
        &ada,
        &gw.url,
        &json!({"rig": "sim", "duration_s": 10, "trajectory": {"kind": "step", "target_rad": 0}}),
    )
    .await;
    wait_done(&ada, &gw.url, idle).await;
    // (409: the record, not the request, is at fault.)
    let (s, v) = get(&ada, &u(&format!("/api/v1/experiments/{idle}/frf"))).await;
    assert_eq!(s, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("shows no excitation of theta_m -> gamma_c"), "{v}");
    let (s, v) = post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": idle})).await;
    assert_eq!(s, 409, "{v}");
    let short = submit(&ada, &gw.url, &json!({"rig": "sim", "duration_s": 0.1})).await;
    wait_done(&ada, &gw.url, short).await;
    let (s, v) = get(&ada, &u(&format!("/api/v1/experiments/{short}/frf"))).await;
    assert_eq!(s, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("has 50 samples"), "{v}");
    let id = submit(&ada, &gw.url, &noise(0.0)).await;
    wait_done(&ada, &gw.url, id).await;
    let (s, v) = get(&ada, &u(&format!("/api/v1/experiments/{id}/frf?nperseg=40000"))).await;
    assert_eq!(s, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("more than half"), "{v}");
    for (q, field) in [("nperseg=10", "nperseg"), ("f_max_hz=900", "f_max_hz"), ("input=speed", "input")] {
        let (s, v) = get(&ada, &u(&format!("/api/v1/experiments/{id}/frf?{q}"))).await;
        assert_eq!(s, 422, "{q}: {v}");
        assert!(v["detail"].as_str().unwrap().contains(field), "{q}: {v}");
    }
    let (s, v) = get(
        &ada,
        &u(&format!("/api/v1/experiments/{id}/frf?input=theta_t_ref&output=theta_t&nperseg=4096&f_max_hz=30")),
    )
    .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["frequency_hz"].as_array().unwrap().len(), 1 + (30.0 * 4096.0 / 500.0) as usize);
    for (body, field) in
        [(json!({"experiment": id, "modes": 9}), "modes"), (json!({"experiment": id, "f_max_hz": 300}), "f_max_hz")]
    {
        let (s, v) = post(&ada, &u("/api/v1/analysis/identify"), &body).await;
        assert_eq!((s, v["field"].as_str()), (422, Some(field)), "{body}: {v}");
    }
    let (s, v) =
        post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": id, "f_min_hz": 5, "f_max_hz": 5})).await;
    assert_eq!(s, 409, "an empty band: {v}");
    let narrow = json!({"experiment": id, "modes": 8, "f_min_hz": 1, "f_max_hz": 1.5});
    let (s, v) = post(&ada, &u("/api/v1/analysis/identify"), &narrow).await;
    assert_eq!(s, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("too few for 8 modes"), "{v}");
    assert_eq!(post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": 99999})).await.0, 404);
    gw.stop();
}

/// Replays `id` over HTTP.
async fn replay(c: &reqwest::Client, base: &str, id: i64) -> Value {
    let (s, v) = post(c, &format!("{base}/api/v1/experiments/{id}/replay"), &json!(null)).await;
    assert_eq!(s, 200, "{v}");
    v
}

/// `rig-gateway verify ID`: its exit code and JSON.
fn verify(dir: &std::path::Path, id: i64) -> (i32, Value) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
        .args(["verify", &id.to_string(), "--data-dir"])
        .arg(dir)
        .env("RIG_GATEWAY_LOG", "error")
        .output()
        .unwrap();
    let v = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
    (out.status.code().unwrap_or(-1), v)
}

#[tokio::test(flavor = "multi_thread")]
async fn batch_and_realtime_records_replay_bit_for_bit_and_a_changed_model_is_named() {
    let dir = temp_dir("replay");
    user_add(&dir, "admin", "admin");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let batch = submit(&c, &gw.url, &json!({"rig": "sim", "seed": 9, "payload": {"mass_kg": 0.2}})).await;
    let rt = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 2, "seed": 3})).await;
    for id in [batch, rt] {
        let done = wait_done(&c, &gw.url, id).await;
        assert_eq!(done["status"], "succeeded", "{done}");
        let r = replay(&c, &gw.url, id).await;
        assert_eq!((r["verdict"].as_str(), r["identical"].as_bool()), (Some("identical"), Some(true)), "{r}");
        assert_eq!(r["compared"], done["sample_count"], "{r}");
        assert_eq!(r["digest_stored"], r["digest_replayed"], "{r}");
        assert!(r["digest_stored"].as_str().unwrap().starts_with("sha256:"));
        assert_eq!(r["model_version_stored"], r["model_version_now"]);
        assert!(r.get("first_difference").is_none());
    }
    let (s, v) = post(&c, &format!("{}/api/v1/experiments/999/replay", gw.url), &json!(null)).await;
    assert_eq!(s, 404, "{v}");
    // The same from the command line, for CI, beside the serving gateway.
    let (code, v) = verify(&dir, batch);
    assert_eq!((code, v["verdict"].as_str()), (0, Some("identical")), "{v}");
    gw.stop();

    // A record whose samples another model made: change one sample of each record, and for
    // the realtime one the model version it names too.
    let db = dir.join("gateway.sqlite");
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display())).await.unwrap();
    for id in [batch, rt] {
        let (first, mut data): (i64, Vec<u8>) = sqlx::query_as(
            "SELECT first_seq, data FROM sample_blocks WHERE experiment_id = ? ORDER BY first_seq LIMIT 1",
        )
        .bind(id)
        .fetch_one(&pool)
        .await
        .unwrap();
        // Sample 7's theta_m (bytes 32..40 of its 76-byte record), one ulp away.
        let at = 7 * 76 + 32;
        let v = f64::from_le_bytes(data[at..at + 8].try_into().unwrap());
        data[at..at + 8].copy_from_slice(&f64::from_bits(v.to_bits() + 1).to_le_bytes());
        sqlx::query("UPDATE sample_blocks SET data = ? WHERE experiment_id = ? AND first_seq = ?")
            .bind(data)
            .bind(id)
            .bind(first)
            .execute(&pool)
            .await
            .unwrap();
    }
    sqlx::query("UPDATE experiments SET model_version = '0' WHERE id = ?").bind(rt).execute(&pool).await.unwrap();
    pool.close().await;
    let (code, v) = verify(&dir, batch);
    assert_eq!((code, v["verdict"].as_str(), v["identical"].as_bool()), (1, Some("different"), Some(false)), "{v}");
    assert_eq!(
        (v["first_difference"]["seq"].as_u64(), v["first_difference"]["field"].as_str()),
        (Some(7), Some("theta_m"))
    );
    let (code, v) = verify(&dir, rt);
    assert_eq!((code, v["verdict"].as_str()), (1, Some("model-changed")), "{v}");
    assert!(v["detail"].as_str().unwrap().contains("model version 0"), "{v}");
    assert_eq!(verify(&dir, 999).0, 2);
}

#[tokio::test(flavor = "multi_thread")]
async fn tuned_gains_beat_the_papers_in_simulation_and_pass_eq23() {
    let dir = temp_dir("tune");
    user_add(&dir, "admin", "admin");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let u = |p: &str| format!("{}{p}", gw.url);
    let (s, t) = post(&c, &u("/api/v1/analysis/tune"), &json!({})).await;
    assert_eq!(s, 200, "{t}");
    let (best, base) = (&t["best"], &t["base"]);
    assert_eq!((best["eq23_holds"].as_bool(), best["feasible"].as_bool()), (Some(true), Some(true)), "{best}");
    assert_eq!((base["gains"]["kc"].as_f64(), base["gains"]["df"].as_f64()), (Some(0.7), Some(1.0)), "the paper's");
    assert!(best["decay_per_s"].as_f64().unwrap() > base["decay_per_s"].as_f64().unwrap(), "{best}\n{base}");
    assert!(best["min_damping"].as_f64().unwrap() > 0.0, "{best}");
    let payloads: Vec<f64> = t["payloads_kg"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(payloads.iter().zip([0.0, 0.1, 0.2, 0.3]).all(|(a, b)| (a - b).abs() < 1e-12), "{payloads:?}");
    assert_eq!(t["map"]["kc"].as_array().unwrap().len(), 40);
    assert!(t["map"]["damping"].as_array().unwrap().iter().all(|r| r.as_array().unwrap().len() == 40));
    assert_eq!(best["attenuation_db"].as_array().unwrap().len(), 2, "per verification payload");
    // In simulation at 0.3 kg, the proposal settles sooner and vibrates less than the paper's.
    let (mine, paper) = (&t["verification"][0], &t["base_verification"]);
    assert_eq!(
        (mine["kc"].as_f64(), mine["df"].as_f64()),
        (best["gains"]["kc"].as_f64(), best["gains"]["df"].as_f64())
    );
    let at = |r: &Value, k: &str| r["runs"][1][k].as_f64().unwrap();
    assert_eq!(mine["runs"][1]["payload_kg"], 0.3);
    assert!(at(mine, "settling_time_s") < at(paper, "settling_time_s"), "{mine}\n{paper}");
    assert!(at(mine, "residual_vibration_rms_rad") < at(paper, "residual_vibration_rms_rad"), "{mine}\n{paper}");
    assert!(mine["score"].as_f64().unwrap() < 1.0);
    // And it runs as an experiment: the proposed gains at 0.3 kg beat the paper's there too.
    let run = |g: &Value| json!({"rig": "sim", "gains": g, "payload": {"mass_kg": 0.3}});
    let a = submit(&c, &gw.url, &run(&best["gains"])).await;
    let b = submit(&c, &gw.url, &run(&json!({}))).await;
    let (a, b) = (wait_done(&c, &gw.url, a).await, wait_done(&c, &gw.url, b).await);
    assert!(a["metrics"]["settling_time_s"].as_f64() < b["metrics"]["settling_time_s"].as_f64(), "{a}\n{b}");

    // alpha_hat and beta too, on request: never a worse proposal, Eq. (23) still holds.
    let (s, t2) = post(&c, &u("/api/v1/analysis/tune"), &json!({"tune_alpha_beta": true})).await;
    assert_eq!((s, t2["best"]["eq23_holds"].as_bool()), (200, Some(true)), "{t2}");
    assert!(t2["verification"][0]["score"].as_f64() <= t["verification"][0]["score"].as_f64(), "{t2}");
    for (body, field) in [
        (json!({"kc_min": 0}), "kc_min"),
        (json!({"df_max": 101}), "df_max"),
        (json!({"points": 1}), "points"),
        (json!({"payload_max_kg": 0.5}), "payload_max_kg"),
        (json!({"modes": 9}), "modes"),
    ] {
        let (s, v) = post(&c, &u("/api/v1/analysis/tune"), &body).await;
        assert_eq!((s, v["field"].as_str()), (422, Some(field)), "{body}: {v}");
    }
    let (s, v) = post(
        &c,
        &u("/api/v1/analysis/tune"),
        &json!({"kc_min": 60, "kc_max": 100, "df_min": 60, "df_max": 100, "points": 3}),
    )
    .await;
    assert_eq!(s, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("Eq. (23)"), "{v}");
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn an_identified_model_is_a_plant_for_runs_and_analyses() {
    let dir = temp_dir("identified-plant");
    user_add(&dir, "admin", "admin");
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    let gw = Gateway::start(&dir);
    let (ada, bob) = (client_with(&token_for(&dir, "ada")), client_with(&token_for(&dir, "bob")));
    let u = |p: &str| format!("{}{p}", gw.url);
    let rec = submit(&ada, &gw.url, &noise(0.0)).await;
    wait_done(&ada, &gw.url, rec).await;
    let (s, m) = post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": rec})).await;
    assert_eq!(s, 201, "{m}");
    let mid = m["id"].as_i64().unwrap();
    let plant = json!({"identified": mid});

    // The paper's experiment on the identified arm, beside the same on Table I's.
    let on_model = submit(&ada, &gw.url, &json!({"rig": "sim", "plant": plant})).await;
    let on_table1 = submit(&ada, &gw.url, &json!({"rig": "sim"})).await;
    let (a, b) = (wait_done(&ada, &gw.url, on_model).await, wait_done(&ada, &gw.url, on_table1).await);
    assert_eq!(a["status"], "succeeded", "{a}");
    let stored = &a["request"]["plant"];
    assert_eq!(stored["identified"], mid);
    assert_eq!(stored["model"]["modes"].as_array().unwrap().len(), 3, "the record keeps the plant it ran on: {stored}");
    let (ma, mb) = (&a["metrics"], &b["metrics"]);
    let d = |k: &str| (ma[k].as_f64().unwrap() - mb[k].as_f64().unwrap()).abs();
    assert!(d("overshoot_pct") < 3.0 && d("settling_time_s") < 0.3 && d("peak_gamma_c_nm") < 0.1, "{ma}\n{mb}");
    assert_ne!(ma, mb, "another plant, other samples");
    let r = replay(&ada, &gw.url, on_model).await;
    assert_eq!(r["verdict"], "identical", "{r}");

    // Analyses take it too, and say so.
    let (s, v) = post(&ada, &u("/api/v1/analysis/stability"), &json!({"plant": plant})).await;
    assert_eq!((s, v["closed_loop"]["stable"].as_bool()), (200, Some(true)), "{v}");
    let (s, v) = post(&ada, &u("/api/v1/analysis/frf"), &json!({"plant": plant})).await;
    assert_eq!(s, 200, "{v}");
    let (s, t) = post(&ada, &u("/api/v1/analysis/tune"), &json!({"plant": plant, "points": 12})).await;
    assert_eq!(s, 200, "{t}");
    assert_eq!(t["plant"]["identified"], mid, "the answer names the model it designed on");
    assert!(t["plant"]["model"]["modes"].is_array());

    // Another student's model is not a plant for bob; a missing one is a 404.
    let (s, v) = post(&bob, &u("/api/v1/experiments"), &json!({"rig": "sim", "plant": plant})).await;
    assert_eq!(s, 403, "{v}");
    let (s, v) = post(&ada, &u("/api/v1/analysis/stability"), &json!({"plant": {"identified": 999}})).await;
    assert_eq!(s, 404, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("no model 999"), "{v}");
    gw.stop();
}
