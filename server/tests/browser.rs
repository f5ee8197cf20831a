//! The dashboard in headless Chromium (Debian's `chromium`, driven by Playwright for Python
//! with no browser download: `tests/browser/dashboard.py`), against the real binary on a
//! loopback port. The script logs in, submits the paper's experiment, watches live samples
//! move the plot, downloads the CSV, compares two runs, books a slot, uses the e-stop; this
//! test then checks from the API that what the browser did happened. axe-core audits every
//! screen photographed. Screenshots of every page land in `target/tmp/browser/` (and, with
//! `RIG_GATEWAY_DOCS_SHOTS=DIR`, README's in DIR: docs/screenshots/refresh.sh); any console
//! error fails the script. A second script
//! (`tests/browser/hardware.py`) shows a real rig (the emulator) and its digital twin.

use crate::common::*;
use serde_json::Value;

fn chromium() -> String {
    let path = std::env::var("RIG_GATEWAY_TEST_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    assert!(std::path::Path::new(&path).exists(), "no {path}: run ./test.sh, which installs Debian's chromium");
    path
}

#[tokio::test(flavor = "multi_thread")]
async fn a_student_and_an_instructor_use_the_dashboard_in_chromium() {
    let dir = temp_dir("browser");
    let gw = Gateway::start(&dir);
    let ada = user_add(&dir, "ada", "student");
    let ian = user_add(&dir, "ian", "instructor");
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("browser");
    let _ = std::fs::remove_dir_all(&out);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/browser/dashboard.py");
    let mut cmd = tokio::process::Command::new(venv_python());
    cmd.arg(script)
        .args(["--base", &gw.url, "--student", &format!("ada:{ada}"), "--instructor", &format!("ian:{ian}")])
        .arg("--out")
        .arg(&out)
        .args(["--chromium", &chromium()]);
    if let Ok(docs) = std::env::var("RIG_GATEWAY_DOCS_SHOTS") {
        cmd.args(["--docs", &docs]);
    }
    let run = cmd.output().await.expect("run the browser script");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "browser script failed:\n{stdout}\n{stderr}");
    let seen: Value = serde_json::from_str(stdout.lines().last().unwrap()).expect("the script's JSON line");
    eprintln!("browser: {seen}\n{stderr}");

    // What the browser did, seen from the API as an admin.
    let c = gw.client();
    let ids = &seen["experiments"];
    let (_, irc) = get(&c, &format!("{}/api/v1/experiments/{}", gw.url, ids["irc"])).await;
    assert_eq!(irc["owner"], "ada");
    assert_eq!(irc["status"], "succeeded");
    assert_eq!(irc["request"]["controller"], "irc");
    assert_eq!(irc["request"]["payload"]["mass_kg"], 0.3);
    let (_, pd) = get(&c, &format!("{}/api/v1/experiments/{}", gw.url, ids["pd"])).await;
    assert_eq!(pd["request"]["controller"], "pd");
    assert_eq!(pd["request"]["trajectory"], irc["request"]["trajectory"], "run again keeps the trajectory");
    let (_, rt) = get(&c, &format!("{}/api/v1/experiments/{}", gw.url, ids["realtime"])).await;
    assert_eq!(rt["request"]["pacing"], "realtime");
    assert!(
        rt["status_history"]
            .as_array()
            .unwrap()
            .iter()
            .any(|h| h["detail"].as_str().is_some_and(|d| d.contains("e-stop"))),
        "the e-stop stopped the realtime run: {}",
        rt["status_history"]
    );
    let (_, rigs) = get(&c, &format!("{}/api/v1/rigs", gw.url)).await;
    assert_ne!(rigs[0]["state"], "faulted", "the instructor cleared the fault");
    assert_eq!(rigs[0]["mounted_payload"]["mass_kg"], 0.3, "the instructor set the payload");
    // From now, 14 days: the slot booked for tomorrow.
    let (_, books) = get(&c, &format!("{}/api/v1/bookings", gw.url)).await;
    let items = books["items"].as_array().unwrap();
    assert_eq!(items.len(), 1, "{books}");
    assert_eq!(items[0]["user"], "ada");
    let (s, e) = (items[0]["start"].as_str().unwrap(), items[0]["end"].as_str().unwrap());
    assert!(s.ends_with("10:00:00Z") && e.ends_with("10:45:00Z"), "booked 10:00-10:30 and extended by 15 min: {s} {e}");
    let (_, audit) = get(&c, &format!("{}/api/v1/audit", gw.url)).await;
    assert!(audit.to_string().contains("rig.estop"), "the e-stop is in the audit log");
    for name in [
        "01-login",
        "05-detail",
        "07-compare",
        "08b-tune",
        "09-live",
        "11-estop",
        "12-bookings",
        "14-monitor",
        "15-class",
        "18-help",
        "phone-rigs",
        "phone-live-sim",
        "phone-monitor",
        "dark-rigs",
    ] {
        let f = out.join(format!("{name}.png"));
        assert!(std::fs::metadata(&f).map(|m| m.len() > 1000).unwrap_or(false), "screenshot {}", f.display());
    }
    assert!(seen["tuned_kc"].as_f64().is_some_and(|k| k != 0.7), "the tune's proposal went into the form: {seen}");
    assert_eq!(seen["class_csv_rows"], 3, "the class CSV holds the student's three succeeded runs");
    let (_, ident) = get(&c, &format!("{}/api/v1/experiments/{}", gw.url, ids["identification"])).await;
    assert_eq!(
        ident["request"]["trajectory"]["kind"], "multisine",
        "the identification experiment was the designed one"
    );
    // axe-core ran on every screen photographed (the script fails on a serious finding).
    let shots = seen["screenshots"].as_array().unwrap().len();
    assert!(shots >= 40, "{shots} screens");
    assert_eq!(seen["axe"].as_object().unwrap().len(), shots, "axe-core on every screen: {}", seen["axe"]);
    assert_eq!(seen["console_errors"].as_array().unwrap().len(), 0);
}

/// A real rig in the dashboard (`tests/browser/hardware.py`): the gateway with a
/// `rig-emulator` behind a `udp` rig whose node goes silent 1 s into a run. The student sees
/// the node on the rigs page, the faulted run with its digital twin, and carries on with the
/// twin in one click; this test then checks the twin run from the API.
#[tokio::test(flavor = "multi_thread")]
async fn a_student_sees_a_real_rig_and_carries_on_with_its_twin_in_chromium() {
    let dir = temp_dir("browser-hw");
    let mut emu = crate::common::emu::Emu::spawn(&[
        "--udp",
        "127.0.0.1:0",
        "--lockstep",
        "--seed",
        "5",
        "--faults",
        "silence_at_s=1",
    ]);
    let addr = emu.wait_for("listening", 20)["udp"].as_str().unwrap().to_string();
    let cfg = dir.join("gateway.toml");
    std::fs::write(&cfg, format!("[[rigs]]\nid = \"arm1\"\nkind = \"udp\"\nnode = \"{addr}\"\nsilence_ms = 50\n"))
        .unwrap();
    user_add(&dir, "admin", "admin");
    let ada = user_add(&dir, "ada", "student");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = client_with(&token_for(&dir, "ada"));
    poll("the node online", 30, || {
        let (c, base) = (c.clone(), gw.url.clone());
        async move {
            let (_, v) = get(&c, &format!("{base}/api/v1/rigs")).await;
            (v[0]["state"] == "idle").then_some(())
        }
    })
    .await;
    let job =
        submit(&c, &gw.url, &serde_json::json!({"rig": "arm1", "pacing": "realtime", "seed": 5, "duration_s": 3}))
            .await;
    let done = wait_done(&c, &gw.url, job).await;
    assert_eq!(done["status"], "failed", "{done}");

    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("browser-hw");
    let _ = std::fs::remove_dir_all(&out);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/browser/hardware.py");
    let run = tokio::process::Command::new(venv_python())
        .arg(script)
        .args(["--base", &gw.url, "--student", &format!("ada:{ada}"), "--rig", "arm1"])
        .args(["--experiment", &job.to_string(), "--chromium", &chromium()])
        .arg("--out")
        .arg(&out)
        .output()
        .await
        .expect("run the browser script");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "browser script failed:\n{stdout}\n{stderr}");
    let seen: Value = serde_json::from_str(stdout.lines().last().unwrap()).expect("the script's JSON line");
    eprintln!("browser: {seen}");
    let twin = seen["twin_run"].as_i64().expect("the twin run's id");
    let (_, v) = get(&c, &format!("{}/api/v1/experiments/{twin}", gw.url)).await;
    assert_eq!((v["status"].as_str(), v["request"]["twin"].as_bool()), (Some("succeeded"), Some(true)), "{v}");
    assert_eq!((v["rig"].as_str(), v["owner"].as_str()), (Some("arm1"), Some("ada")));
    for name in ["hw-01-rigs", "hw-02-faulted-run", "hw-03-twin-run"] {
        let f = out.join(format!("{name}.png"));
        assert!(std::fs::metadata(&f).map(|m| m.len() > 1000).unwrap_or(false), "screenshot {}", f.display());
    }
    assert_eq!(seen["console_errors"].as_array().unwrap().len(), 0);
    drop(emu);
    gw.stop();
}

/// The dashboard's files from the binary, as a browser gets them: every page address gives
/// the shell without a login, files revalidate by ETag (304), the vendored library is
/// immutable, text is gzipped when asked, and the API stays closed.
#[tokio::test]
async fn the_dashboard_is_served_from_the_binary_cached_and_gzipped() {
    let dir = temp_dir("web");
    let gw = Gateway::start(&dir);
    let c = anonymous();
    for page in [
        "/",
        "/login",
        "/live/sim",
        "/experiments",
        "/experiments/new",
        "/experiments/7",
        "/compare",
        "/frf",
        "/bookings",
        "/monitor",
    ] {
        let r = c.get(format!("{}{page}", gw.url)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{page}");
        assert!(r.headers()["content-type"].to_str().unwrap().starts_with("text/html"), "{page}");
        assert_eq!(r.headers()["cache-control"], "no-cache");
        assert!(r.headers()["content-security-policy"].to_str().unwrap().contains("default-src 'self'"));
        assert!(r.text().await.unwrap().contains("/assets/js/app.js"));
    }
    // A mistyped page address: a browser gets the dashboard (which says "Not found") with a
    // 404; the API's unknown routes, and a client not asking for HTML, get problem+json.
    for (path, accept, html) in [
        ("/experiment/1", "text/html,application/xhtml+xml", true),
        ("/help/", "text/html", true),
        ("/experiment/1", "application/json", false),
        ("/api/v1/nothing", "text/html", false),
        ("/assets/nothing.js", "text/html", false),
    ] {
        let r = c.get(format!("{}{path}", gw.url)).header("accept", accept).send().await.unwrap();
        assert_eq!(r.status(), 404, "{path}");
        let ct = r.headers()["content-type"].to_str().unwrap().to_string();
        assert_eq!(ct.starts_with("text/html"), html, "{path} {accept}: {ct}");
        if !html {
            assert!(ct.starts_with("application/problem+json"), "{path}: {ct}");
        }
    }
    let js = c.get(format!("{}/assets/js/app.js", gw.url)).send().await.unwrap();
    assert_eq!(js.status(), 200);
    let etag = js.headers()["etag"].clone();
    let again = c.get(format!("{}/assets/js/app.js", gw.url)).header("if-none-match", etag).send().await.unwrap();
    assert_eq!(again.status(), 304);
    let lib = c
        .get(format!("{}/assets/vendor/uplot-1.6.32/uPlot.iife.min.js", gw.url))
        .header("accept-encoding", "gzip")
        .send()
        .await
        .unwrap();
    assert_eq!(lib.status(), 200);
    assert!(lib.headers()["cache-control"].to_str().unwrap().contains("immutable"));
    assert_eq!(lib.headers()["content-encoding"], "gzip");
    let gz = lib.bytes().await.unwrap().len();
    let plain = c.get(format!("{}/assets/vendor/uplot-1.6.32/uPlot.iife.min.js", gw.url)).send().await.unwrap();
    assert!(plain.headers().get("content-encoding").is_none());
    let raw = plain.bytes().await.unwrap().len();
    assert!(gz * 2 < raw, "gzip: {gz} of {raw} bytes");
    let licence = c.get(format!("{}/assets/vendor/uplot-1.6.32/LICENSE", gw.url)).send().await.unwrap();
    assert!(licence.text().await.unwrap().contains("MIT"));
    // Unknown files and paths are 404; the API still needs a credential.
    assert_eq!(c.get(format!("{}/assets/nope.js", gw.url)).send().await.unwrap().status(), 404);
    assert_eq!(c.get(format!("{}/nope", gw.url)).send().await.unwrap().status(), 404);
    assert_eq!(c.get(format!("{}/api/v1/experiments", gw.url)).send().await.unwrap().status(), 401);
    assert_eq!(c.get(format!("{}/metrics", gw.url)).send().await.unwrap().status(), 401);
}
