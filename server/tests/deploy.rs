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
