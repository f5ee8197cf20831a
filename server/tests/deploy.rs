//! The deployment files against the real binary: docker/Dockerfile, docker/compose.yaml,
//! docker/router.json5 and deploy/rig-gateway.service name only flags, environment
//! variables, ports and paths the binary has, and the image's health command reports a real
//! gateway up and a closed port down (tests/deploy/check.py; there is no Docker engine here,
//! and CI runs the Dockerfile's build script, docker/build.sh).

mod common;

use common::*;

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
