//! The paper's workflow on stored records, against the real binary: the FRF of a noise
//! experiment (Fig. 5), the arm identified from it (Eq. 24's form) at 0 and 0.3 kg against the
//! model the simulation runs, and the refusals that say what is wrong with a record.

use crate::common::*;
use serde_json::{json, Value};

fn noise(mass: f64, seed: u64) -> Value {
    json!({"rig": "sim", "controller": "pd", "duration_s": 120, "payload": {"mass_kg": mass}, "seed": seed,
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

    // Every payload of the range, each with another noise seed (rt-core's `identify` test
    // sweeps more seeds without the HTTP round trip).
    for (mass, seed) in [(0.0, 1), (0.1, 7), (0.2, 1234), (0.3, 99)] {
        let id = submit(&ada, &gw.url, &noise(mass, seed)).await;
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
        // Inside the excited band the estimate is coherent: the mean over 2-20 Hz is 0.52 to
        // 0.85 for these records (printed), below rt-core's open-loop Welch test (0.98)
        // because here the input is the joint angle in closed loop and the gauge is noisy;
        // an FRF whose input did not drive the output would be near 0.
        let coh: Vec<f64> = f["coherence"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let freq: Vec<f64> = f["frequency_hz"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let band: Vec<f64> = freq.iter().zip(&coh).filter(|(f, _)| (2.0..20.0).contains(*f)).map(|(_, c)| *c).collect();
        let mean = band.iter().sum::<f64>() / band.len() as f64;
        eprintln!("FRF M_P {mass}, seed {seed}: mean coherence in 2-20 Hz {mean:.3}");
        assert!(mean > 0.45, "M_P {mass}, seed {seed}: mean coherence in 2-20 Hz {mean}");
        let (_, truth) = get(&ada, &u(&format!("/api/v1/model?payload_kg={mass}"))).await;

        let (s, m) = post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": id, "modes": 3})).await;
        assert_eq!(s, 201, "{m}");
        for (i, (a, b)) in m["modes"].as_array().unwrap().iter().zip(truth["modes"].as_array().unwrap()).enumerate() {
            let rel =
                |k: &str, l: &str| (a[k].as_f64().unwrap() - b[l].as_f64().unwrap()).abs() / b[l].as_f64().unwrap();
            let at = format!("M_P {mass}, seed {seed}, mode {}: {a} vs {b}", i + 1);
            // The rules and why: rt-core/tests/identify.rs, which sweeps the same fit over
            // more seeds. The first mode is either found or flagged; the others are found;
            // damping is checked where the record resolves the peak (the third mode).
            let (c, coh, le) = (
                a["confidence"].as_f64().unwrap(),
                a["coherence"].as_f64().unwrap(),
                a["local_error"].as_f64().unwrap(),
            );
            let accurate = rel("frequency_hz", "frequency_hz") < 0.02 && rel("residue", "residue") < 0.15;
            if i == 0 {
                assert!(accurate || c < 0.3, "wrong, yet confident: {at}");
            } else {
                assert!(accurate, "{at}");
            }
            let (z, zm) = (a["damping_ratio"].as_f64().unwrap(), b["damping_ratio"].as_f64().unwrap());
            assert!(z > 0.0 && z < 0.05, "damping: {at}");
            if i == 2 {
                assert!(z / zm < 2.0 && zm / z < 2.0, "damping: {at}");
            }
            let f = a["frequency_hz"].as_f64().unwrap();
            assert!((a["omega_rad_s"].as_f64().unwrap() - std::f64::consts::TAU * f).abs() < 1e-9 * f, "{at}");
            assert!((c - coh * (1.0 - le.min(1.0))).abs() < 1e-9, "confidence = coherence x (1 - misfit): {at}");
        }
        assert_eq!(m["payload"]["mass_kg"], mass);
        assert_eq!(m["modes"].as_array().unwrap().len(), 3);
        // The relative misfit: 0.13 to 0.35 over the seeds of this test and rt-core's sweep
        // (rt-core/tests/identify.rs), most of it around the first mode (issue 26).
        let e = m["fit_error"].as_f64().unwrap();
        eprintln!("identify M_P {mass}, seed {seed}: fit error {e:.3}");
        assert!(e > 0.0 && e < 0.4, "{m}");
        let j = m["feedthrough_kgm2"].as_f64().unwrap();
        assert!(j > 0.0, "the modes left out have inertia: {m}");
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
    let id = submit(&ada, &gw.url, &noise(0.0, 1)).await;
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

/// Runs the numpy recipe of ARCHITECTURE.md ("Sample blocks") on experiment `id` of the
/// database `db` with the test venv's Python; the SHA-256 of the samples it read, with the
/// overrun flag cleared, as a record's digest is written.
fn numpy_recipe_digest(db: &std::path::Path, id: i64) -> String {
    let tail = format!(
        "import hashlib\ns = samples.copy()\ns['flags'] &= ~np.uint32({})\n\
         print('sha256:' + hashlib.sha256(s.tobytes()).hexdigest())\n",
        rt_core::sample::flags::OVERRUN
    );
    numpy_recipe(db, id, &tail)
}

/// Rewrites the first block of experiment `id` in layout 1, with the recipe's own reader;
/// returns the layout it had.
fn rewrite_first_block_in_layout_1(db: &std::path::Path, id: i64) -> String {
    let tail = format!(
        "first, data, layout = db.execute('SELECT first_seq, data, layout FROM sample_blocks WHERE experiment_id = ? \
         ORDER BY first_seq LIMIT 1', ({id},)).fetchone()\nrw = sqlite3.connect({:?})\n\
         rw.execute('UPDATE sample_blocks SET data = ?, layout = 1 WHERE experiment_id = ? AND first_seq = ?', \
         (block(first, data, layout).tobytes(), {id}, first))\nrw.commit()\nprint(layout)\n",
        db.display().to_string()
    );
    numpy_recipe(db, id, &tail)
}

/// The recipe, as written, on experiment `id` of `db`, then `tail`; what it printed.
fn numpy_recipe(db: &std::path::Path, id: i64, tail: &str) -> String {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../ARCHITECTURE.md")).unwrap();
    let start = doc.find("Reading the file yourself (numpy").expect("the recipe's heading");
    let code: Vec<&str> = doc[start..]
        .lines()
        .skip(2)
        .take_while(|l| l.is_empty() || l.starts_with("    "))
        .map(|l| l.strip_prefix("    ").unwrap_or(l))
        .collect();
    let code = code.join("\n");
    assert!(code.contains("file:data/gateway.sqlite?mode=ro") && code.contains("(7,))"), "{code}");
    let code = code
        .replace("file:data/gateway.sqlite?mode=ro", &format!("file:{}?mode=ro", db.display()))
        .replace("(7,))", &format!("({id},))"));
    let script = format!("{code}\n{tail}");
    let out = std::process::Command::new(venv_python()).args(["-c", &script]).output().unwrap();
    assert!(out.status.success(), "the recipe failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().trim().to_owned()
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
    let mut digests = Vec::new();
    for id in [batch, rt] {
        let done = wait_done(&c, &gw.url, id).await;
        assert_eq!(done["status"], "succeeded", "{done}");
        let r = replay(&c, &gw.url, id).await;
        digests.push(r["digest_stored"].as_str().unwrap_or_default().to_owned());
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

    // ARCHITECTURE.md's numpy recipe, as written, reads each record back bit for bit: the
    // SHA-256 of what it reads (the overrun flag cleared) is the record's digest.
    let db = dir.join("gateway.sqlite");
    for (id, want) in [batch, rt].into_iter().zip(&digests) {
        assert_eq!(numpy_recipe_digest(&db, id), *want, "experiment {id}");
    }
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display())).await.unwrap();
    let layouts: Vec<i64> = sqlx::query_scalar("SELECT DISTINCT layout FROM sample_blocks WHERE experiment_id = ?")
        .bind(batch)
        .fetch_all(&pool)
        .await
        .unwrap();
    assert_eq!(layouts, [2], "a batch record is stored in the dense layout");
    pool.close().await;
    // A record whose blocks are in both layouts (as a realtime record with a skipped seq
    // is) reads back the same through the recipe and through the gateway.
    assert_eq!(rewrite_first_block_in_layout_1(&db, batch), "2");
    assert_eq!(numpy_recipe_digest(&db, batch), digests[0], "mixed layouts, by the recipe");
    let (code, v) = verify(&dir, batch);
    assert_eq!((code, v["verdict"].as_str()), (0, Some("identical")), "mixed layouts, by the gateway: {v}");

    // A record whose samples another model made: change one sample of each record, and for
    // the realtime one the model version it names too.
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display())).await.unwrap();
    for id in [batch, rt] {
        let (first, mut data, layout): (i64, Vec<u8>, i64) = sqlx::query_as(
            "SELECT first_seq, data, layout FROM sample_blocks WHERE experiment_id = ? ORDER BY first_seq LIMIT 1",
        )
        .bind(id)
        .fetch_one(&pool)
        .await
        .unwrap();
        // Sample 7's theta_m, one ulp away: bytes 32..40 of its 76-byte record in layout 1,
        // 16..24 of its 56 bytes after the 16-byte header in layout 2 (ARCHITECTURE.md).
        let at = match layout {
            1 => 7 * 76 + 32,
            2 => 16 + 7 * 56 + 16,
            other => panic!("layout {other}"),
        };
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
    // Both verification payloads count, the empty arm too: the score is the worse of the two,
    // each half the settling-time ratio and half the residual-vibration ratio to the paper's
    // gains, so a proposal that only helps at 0.3 kg cannot score below 1.
    assert_eq!(
        (mine["runs"][0]["payload_kg"].as_f64(), paper["runs"][0]["payload_kg"].as_f64()),
        (Some(0.0), Some(0.0))
    );
    let per = |k: usize| {
        let (a, b) = (&mine["runs"][k], &paper["runs"][k]);
        let f = |r: &Value, m: &str| r[m].as_f64().unwrap_or_else(|| panic!("{m} at {}: {r}", r["payload_kg"]));
        0.5 * (f(a, "settling_time_s") / f(b, "settling_time_s")
            + f(a, "residual_vibration_rms_rad") / f(b, "residual_vibration_rms_rad"))
    };
    let (at0, at3) = (per(0), per(1));
    eprintln!("tune: per-payload scores {at0:.3} (0 kg), {at3:.3} (0.3 kg), score {}", mine["score"]);
    assert!((mine["score"].as_f64().unwrap() - at0.max(at3)).abs() < 1e-9, "{mine}");
    assert!(at0 < 1.0, "no worse than the paper on the empty arm: {at0} {mine}\n{paper}");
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
    let rec = submit(&ada, &gw.url, &noise(0.0, 1)).await;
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
    // A noise record's model is marked unreliable (its damping is the window's): the tune
    // refuses it, naming the field and why, unless asked.
    let (s, t) = post(&ada, &u("/api/v1/analysis/tune"), &json!({"plant": plant, "points": 12})).await;
    assert_eq!(s, 422, "{t}");
    assert_eq!(t["field"], "plant.identified", "{t}");
    assert!(t["detail"].as_str().unwrap().contains("unreliable"), "{t}");
    let (s, t) =
        post(&ada, &u("/api/v1/analysis/tune"), &json!({"plant": plant, "points": 12, "allow_unreliable": true})).await;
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

/// The new-experiment form's preview is the reference the run will follow: for each kind of
/// trajectory (the noise one with its seed), the preview sampled at the loop's ticks equals
/// the `theta_t_ref` the batch run of the same request stored, and its derivatives are those
/// of its angle (central differences).
#[tokio::test(flavor = "multi_thread")]
async fn the_trajectory_preview_is_the_reference_the_run_follows() {
    let dir = temp_dir("preview");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let u = |p: &str| format!("{}{p}", gw.url);
    // 1 s of record: 500 samples at t = seq / 500; 501 preview points land on those ticks.
    let kinds = [
        json!({"kind": "bezier", "order": 6, "target_rad": 0.4, "duration_s": 0.6}),
        json!({"kind": "min-jerk", "target_rad": -0.3, "duration_s": 0.8}),
        json!({"kind": "step", "target_rad": 0.2}),
        json!({"kind": "chirp", "amplitude_rad": 0.1, "f0_hz": 0.5, "f1_hz": 4, "duration_s": 1}),
        json!({"kind": "noise", "rms_rad": 0.02, "f_lo_hz": 0.3, "f_hi_hz": 25}),
    ];
    for traj in kinds {
        let seed = 77;
        let (s, p) = post(
            &c,
            &u("/api/v1/analysis/trajectory"),
            &json!({"trajectory": traj, "duration_s": 1, "points": 501, "seed": seed}),
        )
        .await;
        assert_eq!(s, 200, "{traj}: {p}");
        let col = |k: &str| -> Vec<f64> { p[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect() };
        let (t, theta, dtheta, ddtheta) = (col("t"), col("theta"), col("dtheta"), col("ddtheta"));
        assert_eq!((t.len(), theta.len(), dtheta.len(), ddtheta.len()), (501, 501, 501, 501), "{traj}");
        assert!(theta.iter().any(|x| x.abs() > 1e-3), "{traj}: the preview moves");
        let id = submit(&c, &gw.url, &json!({"rig": "sim", "duration_s": 1, "seed": seed, "trajectory": traj})).await;
        assert_eq!(wait_done(&c, &gw.url, id).await["status"], "succeeded");
        let (_, rec) = get(&c, &u(&format!("/api/v1/experiments/{id}/samples?format=json"))).await;
        let samples = rec["samples"].as_array().unwrap();
        assert_eq!(samples.len(), 500, "{traj}");
        for s in samples {
            let k = s["seq"].as_u64().unwrap() as usize;
            assert!((t[k] - s["t"].as_f64().unwrap()).abs() < 1e-12, "{traj}: preview time {} vs sample {s}", t[k]);
            let r = s["theta_t_ref"].as_f64().unwrap();
            assert!(
                (theta[k] - r).abs() <= 1e-12 * r.abs().max(1.0),
                "{traj} seq {k}: preview {} vs run {r}",
                theta[k]
            );
        }
        if traj["kind"] == "step" {
            // A step's derivatives are zero: the controller sees the jump.
            assert!(dtheta.iter().chain(&ddtheta).all(|x| *x == 0.0), "{traj}");
            continue;
        }
        // The derivatives are the angle's: central differences over h = 2 ms agree to a part in
        // 1e3 of the signal's scale, except for the noise, whose content up to 25 Hz a
        // difference over h misses by (2 pi f h)^2 / 6 = 1.6 % at the top of its band.
        let tol = if traj["kind"] == "noise" { 3e-2 } else { 1e-3 };
        let scale = |v: &[f64]| v.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        let (sd, sdd) = (scale(&dtheta), scale(&ddtheta));
        assert!(sd > 0.0 && sdd > 0.0, "{traj}");
        let h = t[1] - t[0];
        // (Not across the end of a move, where the acceleration steps to 0.)
        let end = traj["duration_s"].as_f64().unwrap_or(f64::INFINITY);
        for k in (1..500).filter(|&k| !(t[k - 1] < end && end <= t[k + 1])) {
            let d = (theta[k + 1] - theta[k - 1]) / (2.0 * h);
            let dd = (dtheta[k + 1] - dtheta[k - 1]) / (2.0 * h);
            assert!((d - dtheta[k]).abs() < tol * sd, "{traj} t {}: dtheta {} vs {d}", t[k], dtheta[k]);
            assert!((dd - ddtheta[k]).abs() < tol * sdd, "{traj} t {}: ddtheta {} vs {dd}", t[k], ddtheta[k]);
        }
    }
    // A different seed is a different noise: the preview follows the seed it is given.
    let seeded = |seed: u64| json!({"trajectory": {"kind": "noise", "rms_rad": 0.02, "f_lo_hz": 0.3, "f_hi_hz": 25}, "seed": seed, "points": 50});
    let (_, a) = post(&c, &u("/api/v1/analysis/trajectory"), &seeded(1)).await;
    let (_, b) = post(&c, &u("/api/v1/analysis/trajectory"), &seeded(2)).await;
    assert_ne!(a["theta"], b["theta"]);
    for (body, field) in [
        (json!({"duration_s": 0}), "duration_s"),
        (json!({"duration_s": 601}), "duration_s"),
        (json!({"points": 1}), "points"),
        (json!({"points": 2001}), "points"),
        (json!({"seed": u64::MAX}), "seed"),
    ] {
        let (s, v) = post(&c, &u("/api/v1/analysis/trajectory"), &body).await;
        assert_eq!((s, v["field"].as_str()), (422, Some(field)), "{body}: {v}");
    }
    gw.stop();
}

/// The identification experiment the gateway designs (issue 26), end to end over HTTP: the
/// design for the heaviest payload (quick), its record as a batch job, the record identified
/// with intervals and a verdict, the model within 1 % of the arm the gateway simulates and
/// trusted by the tune without being asked; a bad design request is refused by its field, and
/// a record too short for its periods is refused saying so.
#[tokio::test(flavor = "multi_thread")]
async fn the_designed_experiment_identifies_the_arm_with_intervals_and_a_verdict() {
    let dir = temp_dir("identification-design");
    user_add(&dir, "admin", "admin");
    user_add(&dir, "ada", "student");
    let gw = Gateway::start(&dir);
    let ada = client_with(&token_for(&dir, "ada"));
    let u = |p: &str| format!("{}{p}", gw.url);
    let (s, d) = post(
        &ada,
        &u("/api/v1/analysis/identification-design"),
        &json!({"payload": {"mass_kg": 0.3}, "quality": "quick", "seed": 4}),
    )
    .await;
    assert_eq!(s, 200, "{d}");
    assert_eq!(d["request"]["trajectory"]["kind"], "multisine", "{d}");
    assert_eq!(d["request"]["controller"], "irc");
    assert_eq!(d["options"].as_array().unwrap().len(), 3);
    assert!(d["promise"].as_str().unwrap().contains("min"), "the length and what it gives, stated: {d}");
    let duration = d["duration_s"].as_f64().unwrap();
    assert_eq!(d["request"]["duration_s"].as_f64().unwrap(), duration);
    assert!(d["rms_rad"].as_f64().unwrap() > 0.0 && d["rms_rad"].as_f64().unwrap() <= 0.01, "{d}");
    let rec = submit(&ada, &gw.url, &d["request"]).await;
    let e = wait_done(&ada, &gw.url, rec).await;
    assert_eq!(e["status"], "succeeded", "{e}");
    assert!(e["metrics"]["peak_voltage_v"].as_f64().unwrap() < 5.0, "the amplitude stays within the range: {e}");
    let (s, m) = post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": rec})).await;
    assert_eq!(s, 201, "{m}");
    assert_eq!(m["estimator"], "periodic", "{m}");
    assert_eq!(m["reliable"], true, "{m}");
    assert_eq!(m["reasons"].as_array().unwrap().len(), 0, "{m}");
    assert_eq!(m["level"], 0.95);
    assert!(m["noise_floor_db"].as_f64().unwrap() < -40.0, "the excitation stands far above the noise: {m}");
    let (_, truth) = get(&ada, &u("/api/v1/model?payload_kg=0.3")).await;
    let fitted = m["modes"].as_array().unwrap();
    assert_eq!(fitted.len(), 3, "{m}");
    for (f, t) in fitted.iter().zip(truth["modes"].as_array().unwrap()) {
        let (ff, tf) = (f["frequency_hz"].as_f64().unwrap(), t["frequency_hz"].as_f64().unwrap());
        assert!((ff - tf).abs() / tf < 0.01, "{f} vs {t}");
        let ci = f["frequency_ci_hz"].as_array().unwrap();
        assert!(ci[0].as_f64().unwrap() <= ff && ff <= ci[1].as_f64().unwrap(), "{f}");
        let (fz, tz) = (f["damping_ratio"].as_f64().unwrap(), t["damping_ratio"].as_f64().unwrap());
        assert!((fz - tz).abs() / tz < 0.25, "{f} vs {t}");
        assert!(f["snr_db"].as_f64().unwrap() > 20.0, "{f}");
    }
    // A reliable model is a plant the tune designs on without being asked.
    let (s, t) =
        post(&ada, &u("/api/v1/analysis/tune"), &json!({"plant": {"identified": m["id"]}, "points": 12})).await;
    assert_eq!(s, 200, "{t}");
    // The model as stored says the same.
    let (s, again) = get(&ada, &format!("{}/api/v1/models/{}", gw.url, m["id"])).await;
    assert_eq!((s, &again["reliable"]), (200, &json!(true)), "{again}");

    // Refusals name their field; a record with fewer than two periods says so.
    for (body, field) in [
        (json!({"quality": "ultra"}), "quality"),
        (json!({"payload": {"mass_kg": 0.5}}), "payload.mass_kg"),
        (json!({"rig": "nosuch"}), "rig"),
    ] {
        let (s, v) = post(&ada, &u("/api/v1/analysis/identification-design"), &body).await;
        assert_eq!((s, v["field"].as_str()), (422, Some(field)), "{body}: {v}");
    }
    // A multisine record too short for two periods is refused before it runs.
    let mut short = d["request"].clone();
    short["duration_s"] = json!(d["settle_s"].as_f64().unwrap() + 1.5 * d["period_s"].as_f64().unwrap());
    let (s, v) = post(&ada, &u("/api/v1/experiments"), &short).await;
    assert_eq!((s, v["field"].as_str()), (422, Some("duration_s")), "{v}");
    assert!(v["detail"].as_str().unwrap().contains("two whole periods"), "{v}");
    // A record that stopped short (here cancelled in real time) is not identified: its
    // status says why.
    let mut rt = d["request"].clone();
    rt["pacing"] = json!("realtime");
    rt["payload"]["mass_kg"] = json!(0.0); // the payload mounted on the rig
    let rec = submit(&ada, &gw.url, &rt).await;
    poll("the realtime run started", 30, || {
        let (c, url) = (ada.clone(), format!("{}/api/v1/experiments/{rec}", gw.url));
        async move { (get(&c, &url).await.1["status"] == "running").then_some(()) }
    })
    .await;
    let (s, v) = post(&ada, &format!("{}/api/v1/experiments/{rec}/cancel", gw.url), &json!({})).await;
    assert!(s < 300, "{v}");
    let e = wait_done(&ada, &gw.url, rec).await;
    let (s, v) = post(&ada, &u("/api/v1/analysis/identify"), &json!({"experiment": rec})).await;
    assert_eq!(s, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains(e["status"].as_str().unwrap()), "{v}");
    // Gains that make the loop unstable give no design.
    let (s, v) = post(
        &ada,
        &u("/api/v1/analysis/identification-design"),
        &json!({"gains": {"alpha": 0.01, "alpha_hat": 0.01, "beta": 0.001, "kc": 100, "df": 100}}),
    )
    .await;
    assert_eq!((s, v["field"].as_str()), (422, Some("gains")), "{v}");
    gw.stop();
}
