//! The deployment files against the real binary: docker/Dockerfile, docker/compose.yaml,
//! docker/router.json5 and deploy/rig-gateway.service name only flags, environment
//! variables, ports and paths the binary has, and the image's health command reports a real
//! gateway up and a closed port down (tests/deploy/check.py; there is no Docker engine here,
//! and CI runs the Dockerfile's build script, docker/build.sh).

use crate::common::*;

#[test]
fn the_deployment_files_agree_with_the_binary() {
    let dir = temp_dir("deploy");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let closed = format!("http://127.0.0.1:{}", free_port());
    let out = std::process::Command::new(venv_python())
        .arg(format!("{}/../tests/deploy/check.py", env!("CARGO_MANIFEST_DIR")))
        .args(["--binary", env!("CARGO_BIN_EXE_rig-gateway"), "--url", &gw.url, "--closed-url", &closed])
        .output()
        .expect("run the check");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or("{}")).unwrap_or_default();
    assert!(out.status.success() && v["ok"] == true, "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(v["checks"].as_object().unwrap().len() >= 30, "{v}");
    gw.stop();
}

#[test]
fn health_says_why_a_gateway_is_not_ready() {
    let closed = format!("http://127.0.0.1:{}", free_port());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
        .args(["health", "--url", &closed, "--timeout-s", "2"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unreachable") && err.contains(&closed), "{err}");
}

/// The environment is a config layer with nested keys (`__` splits them), as the systemd
/// unit and the compose file use it; the product's other variables (`RIG_GATEWAY_LOG`) are
/// not config keys. A bad nested value is refused naming its field; good ones start.
#[test]
fn nested_keys_come_from_the_environment() {
    let gateway = |env: &[(&str, &str)]| {
        let dir = temp_dir("env-keys");
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"));
        c.args(["--listen", "127.0.0.1:0", "--zenoh-listen", "off", "--data-dir"]).arg(&dir);
        c.env("RIG_GATEWAY_LOG", "debug").stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
        for (k, v) in env {
            c.env(k, v);
        }
        c.spawn().expect("start rig-gateway")
    };
    let refused = gateway(&[("RIG_GATEWAY_LIMITS__HOLD_S", "11")]).wait_with_output().expect("exits");
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("limits.hold_s"), "{err}");
    let refused = gateway(&[("RIG_GATEWAY_WORKERS", "0")]).wait_with_output().expect("exits");
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("workers"), "{err}");

    let mut ok = gateway(&[("RIG_GATEWAY_LIMITS__HOLD_S", "0.3"), ("RIG_GATEWAY_WORKERS", "3")]);
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(ok.stdout.take().expect("stdout")), &mut line)
        .expect("a line");
    let _ = ok.kill();
    let out = ok.wait_with_output().expect("stopped");
    assert!(line.starts_with("listening on "), "{line}\n{}", String::from_utf8_lossy(&out.stderr));
}

/// One toolchain floor, and a true one: the workspace's `rust-version` is the Rust the
/// Dockerfile builds with, and no locked package this platform compiles declares a newer one
/// (`cargo metadata`, offline: the build fetched every package already).
#[test]
fn the_declared_toolchain_floor_is_true() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("Cargo.toml");
    let floor = manifest
        .lines()
        .find_map(|l| l.strip_prefix("rust-version = \""))
        .and_then(|v| v.strip_suffix('"'))
        .expect("rust-version in [workspace.package]")
        .to_string();
    // "1.88" and "1.88.0" are the same version: major, minor, patch (missing ones are 0).
    let version = |v: &str| -> [u64; 3] {
        let mut out = [0; 3];
        for (slot, part) in out.iter_mut().zip(v.split('.')) {
            *slot = part.parse().unwrap_or(0);
        }
        out
    };
    let dockerfile = std::fs::read_to_string(root.join("docker/Dockerfile")).expect("Dockerfile");
    assert!(
        dockerfile.contains(&format!("FROM rust:{floor}-bookworm AS build")),
        "docker/Dockerfile must build with rust:{floor}, the workspace's rust-version"
    );
    let host = std::process::Command::new("rustc").arg("-vV").output().expect("rustc -vV");
    let host = String::from_utf8_lossy(&host.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: ").map(str::to_string))
        .expect("the host triple");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--locked", "--offline", "--filter-platform", &host])
        .current_dir(&root)
        .output()
        .expect("cargo metadata");
    assert!(out.status.success(), "cargo metadata: {}", String::from_utf8_lossy(&out.stderr));
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata JSON");
    let built: std::collections::HashSet<&str> =
        m["resolve"]["nodes"].as_array().unwrap().iter().filter_map(|n| n["id"].as_str()).collect();
    let needing_more_than = |floor: &str| -> Vec<String> {
        let mut v: Vec<String> = m["packages"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["id"].as_str().is_some_and(|id| built.contains(id)))
            .filter_map(|p| {
                let need = p["rust_version"].as_str()?;
                (version(need) > version(floor)).then(|| format!("{} {} needs {need}", p["name"], p["version"]))
            })
            .collect();
        v.sort();
        v
    };
    // The positive twin: against an old floor the same scan finds the packages that need more.
    assert!(!needing_more_than("1.60").is_empty(), "the scan reads no package's rust-version");
    let newer = needing_more_than(&floor);
    assert!(newer.is_empty(), "the lockfile needs a newer Rust than rust-version = {floor}: {newer:?}");
}

/// `rig-gateway check-rt`, as a lab's IT runs it before connecting a real arm: every check
/// with a status, the exit code saying whether the loop could run real-time (1 if any check
/// fails), the JSON and the text saying the same, and a bad priority refused naming the flag.
#[test]
fn check_rt_reports_each_check_and_its_exit_code_agrees() {
    let bin = env!("CARGO_BIN_EXE_rig-gateway");
    let json = std::process::Command::new(bin).args(["check-rt", "--json"]).output().expect("check-rt --json");
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).expect("check-rt prints JSON");
    let checks = v["checks"].as_array().expect("checks");
    let names: Vec<&str> = checks.iter().filter_map(|c| c["name"].as_str()).collect();
    for want in ["SCHED_FIFO", "locked memory", "isolated core", "PREEMPT_RT kernel", "RT throttling"] {
        assert!(names.contains(&want), "no {want:?} check: {names:?}");
    }
    for c in checks {
        let status = c["status"].as_str().unwrap_or("");
        assert!(["ok", "warn", "fail"].contains(&status), "{c}");
        // Whatever is not fine says what to change.
        if status != "ok" {
            assert!(c["advice"].as_str().is_some_and(|a| !a.is_empty()), "{c}");
        }
    }
    let failed = checks.iter().any(|c| c["status"] == "fail");
    assert_eq!(v["ok"], !failed, "{v}");
    assert_eq!(json.status.code(), Some(i32::from(failed)), "{v}");
    let cpus = std::thread::available_parallelism().map(|n| n.get() as u64).unwrap_or(0);
    assert_eq!(v["facts"]["cpus"].as_u64(), Some(cpus), "{v}");

    let text = std::process::Command::new(bin).arg("check-rt").output().expect("check-rt");
    assert_eq!(text.status.code(), json.status.code(), "the text and the JSON disagree");
    let out = String::from_utf8_lossy(&text.stdout);
    for c in checks {
        let line = format!("[{:<4}] {}", c["status"].as_str().unwrap_or(""), c["name"].as_str().unwrap_or(""));
        assert!(out.contains(&line), "{line:?} not in:\n{out}");
    }

    let bad = std::process::Command::new(bin).args(["check-rt", "--priority", "0"]).output().expect("check-rt");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(bad.status.code() == Some(2) && err.contains("--priority") && err.contains("1..=99"), "{err}");
}

/// The systemd unit as shipped, checked by `systemd-analyze verify` in a scratch root that
/// holds the system's units, the binary where the unit runs it and the example config where
/// the unit reads it (the install steps of its header, README "For a lab's IT"); then the
/// unit's own command and environment start a gateway with that config.
#[test]
fn the_systemd_unit_verifies_and_its_command_serves() {
    let analyze =
        ["/usr/bin/systemd-analyze", "/bin/systemd-analyze"].into_iter().find(|p| std::path::Path::new(p).exists());
    let Some(analyze) = analyze else {
        let _ = cannot_run("the_systemd_unit_verifies", "no systemd-analyze (Debian's systemd; ./test.sh installs it)");
        return;
    };
    let unit = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/rig-gateway.service")).unwrap();
    let root = temp_dir("systemd-root");
    let copy = |from: &std::path::Path, to: &std::path::Path| {
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(from, to).unwrap();
    };
    // The system's own units (the targets the unit names).
    std::fs::create_dir_all(root.join("usr/lib/systemd")).unwrap();
    let status = std::process::Command::new("cp")
        .args(["-a", "/usr/lib/systemd/system"])
        .arg(root.join("usr/lib/systemd/"))
        .status()
        .unwrap();
    assert!(status.success(), "copy the system's units");
    copy(std::path::Path::new(env!("CARGO_BIN_EXE_rig-gateway")), &root.join("usr/local/bin/rig-gateway"));
    copy(std::path::Path::new("/etc/passwd"), &root.join("etc/passwd"));
    copy(std::path::Path::new("/etc/group"), &root.join("etc/group"));
    std::fs::create_dir_all(root.join("etc/systemd/system")).unwrap();
    std::fs::write(root.join("etc/systemd/system/rig-gateway.service"), &unit).unwrap();
    let example =
        std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway")).args(["config", "example"]).output().unwrap();
    std::fs::create_dir_all(root.join("etc/rig-gateway")).unwrap();
    std::fs::write(root.join("etc/rig-gateway/gateway.toml"), &example.stdout).unwrap();
    let out = std::process::Command::new(analyze)
        .arg("verify")
        .arg(format!("--root={}", root.display()))
        .arg("rig-gateway.service")
        .output()
        .unwrap();
    let said = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success() && !said.contains("rig-gateway.service"), "systemd-analyze verify: {said}");

    // The unit's command and environment, with the scratch root's paths and a free port.
    let exec = unit.lines().find_map(|l| l.strip_prefix("ExecStart=")).expect("ExecStart");
    let mut words = exec.split_whitespace();
    assert_eq!(words.next(), Some("/usr/local/bin/rig-gateway"));
    let data = root.join("var/lib/rig-gateway");
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_rig-gateway"));
    for w in words {
        c.arg(w.replace("/etc/rig-gateway", &root.join("etc/rig-gateway").display().to_string()));
    }
    for kv in unit.lines().filter_map(|l| l.strip_prefix("Environment=")) {
        let (k, v) = kv.split_once('=').unwrap();
        c.env(k, v);
    }
    c.env("RIG_GATEWAY_LISTEN", "127.0.0.1:0")
        .env("RIG_GATEWAY_DATA_DIR", &data)
        .env("RIG_GATEWAY_ZENOH_LISTEN", "off")
        .env("RIG_GATEWAY_RT_PRIORITY", "0")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null());
    let mut child = c.spawn().unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(child.stdout.take().unwrap()), &mut line).unwrap();
    let _ = child.kill();
    let _ = child.wait();
    assert!(line.starts_with("listening on http://127.0.0.1:"), "the unit's command serves: {line:?}");
    assert!(data.join("gateway.sqlite").is_file());
}

/// Logs as a lab keeps them: no colour codes when stderr is a file (the journal, a log
/// file), and with `--log-format json` one JSON object a line.
#[test]
fn logs_carry_no_escape_codes_off_a_terminal_and_json_on_request() {
    for (extra, json) in [(&[][..], false), (&["--log-format", "json"][..], true)] {
        let dir = temp_dir("logs");
        let log = dir.join("gateway.log");
        let gw = Gateway::start_logging(&dir.join("data"), extra, "info", &log);
        assert!(gw.stop().success());
        let text = std::fs::read_to_string(&log).unwrap();
        assert!(text.contains("rig-gateway ready"), "{text}");
        assert!(!text.contains('\x1b'), "no escape codes in a log file: {text:?}");
        if json {
            for line in text.lines().filter(|l| !l.trim().is_empty()) {
                let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
                assert!(v["level"].is_string() && v["fields"].is_object(), "{v}");
            }
        }
    }
}

/// `cpu = N` as a lab sets it for a quiet core: the rig's loop runs on N alone, and every
/// other thread of the gateway (tokio's workers and blocking pool, the drain, SQLite's) is
/// kept off N. A gateway with no pinned rig leaves its threads where they were.
#[test]
fn a_pinned_loop_has_its_core_to_itself() {
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    assert!(cpus >= 2, "this test needs two CPUs to keep one for the loop (this machine has {cpus})");
    let reserved = cpus - 1;
    let dir = temp_dir("pinned");
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, format!("[[rigs]]\nid = \"sim\"\ncpu = {reserved}\n")).unwrap();
    // Zenoh on (a peer on loopback), so that its threads are among those checked.
    let zenoh = format!("tcp/127.0.0.1:{}", free_port());
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap(), "--zenoh-listen", &zenoh]);
    // The loop thread pins itself as it starts; poll for it.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let ts = loop {
        let ts = threads(gw.pid());
        if ts.iter().any(|(n, c)| n == "rt-loop" && c == &[reserved]) {
            break ts;
        }
        assert!(std::time::Instant::now() < deadline, "no rt-loop thread pinned to CPU {reserved}: {ts:?}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let others: Vec<_> = ts.iter().filter(|(n, _)| n != "rt-loop").collect();
    assert!(others.len() >= 3, "{ts:?}");
    assert!(others.iter().any(|(n, _)| n.starts_with("drain-")), "{ts:?}");
    for (name, c) in &others {
        assert!(!c.is_empty() && !c.contains(&reserved), "thread {name} may run on the loop's CPU {reserved}: {c:?}");
    }
    gw.stop();

    let dir = temp_dir("unpinned");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let mine = threads(std::process::id()).into_iter().next().map(|(_, c)| c).unwrap();
    let ts = threads(gw.pid());
    assert!(ts.iter().all(|(_, c)| c == &mine), "an unpinned gateway narrowed its threads: {ts:?} (ours {mine:?})");
    gw.stop();
}

/// Batch simulations run on one thread per worker at `batch_nice` below the gateway's
/// priority (`jobs/sim_thread.rs`), and every other thread keeps the gateway's own; a batch
/// job still runs to its end on them.
#[test]
fn batch_simulations_run_on_threads_of_their_own_at_a_lower_priority() {
    let mine = thread_nice(std::process::id()).into_iter().next().map(|(_, n)| n).unwrap();
    for nice in [7, 0] {
        let dir = temp_dir("nice");
        let cfg = dir.join("gw.toml");
        std::fs::write(&cfg, format!("workers = 3\nbatch_nice = {nice}\n[[rigs]]\nid = \"sim\"\n")).unwrap();
        user_add(&dir, "admin", "admin");
        let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap(), "--zenoh-listen", "off"]);
        // The workers start their threads as the gateway starts; poll for all three.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        let ts = loop {
            let ts = thread_nice(gw.pid());
            if ts.iter().filter(|(n, _)| n.starts_with("batch-sim-")).count() == 3 {
                break ts;
            }
            assert!(std::time::Instant::now() < deadline, "not three batch-sim threads: {ts:?}");
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        for (name, n) in &ts {
            let want = if name.starts_with("batch-sim-") { (mine + nice).min(19) } else { mine };
            assert_eq!(*n, want, "thread {name} at batch_nice {nice}: {ts:?}");
        }
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(async {
            let c = gw.client();
            let id = submit(&c, &gw.url, &serde_json::json!({"rig": "sim", "duration_s": 1})).await;
            let done = wait_done(&c, &gw.url, id).await;
            assert_eq!(done["status"], "succeeded", "{done}");
        });
        gw.stop();
    }
}
