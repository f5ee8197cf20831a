//! Clients nobody here wrote: Python `eclipse-zenoh` and `websockets` (PyPI), run from the
//! venv that `./test.sh` creates (RIG_GATEWAY_TEST_PYTHON points at its interpreter).

use crate::common::*;
use serde_json::Value;

fn script(name: &str) -> String {
    format!("{}/../tests/python/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn run(gw: &Gateway, args: &[&str]) -> Value {
    let out = std::process::Command::new(venv_python())
        .args(args)
        .env("RIG_GATEWAY_TOKEN", &gw.token)
        .output()
        .expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{args:?} failed: stdout {stdout} stderr {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(stdout.lines().last().unwrap_or("{}")).unwrap()
}

#[test]
fn python_zenoh_subscriber_and_queryable() {
    let port = free_port();
    let dir = temp_dir("py-zenoh");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", &endpoint]);
    let v = run(&gw, &[&script("zenoh_client.py"), "--endpoint", &endpoint, "--url", &gw.url, "--duration", "1"]);
    assert_eq!(v["ok"], true, "{v}");
    assert_eq!(v["stored_samples"], 500);
    gw.stop();
}

#[test]
fn python_websockets_client() {
    let dir = temp_dir("py-ws");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let v = run(&gw, &[&script("ws_client.py"), "--url", &gw.url, "--duration", "1"]);
    assert_eq!(v["ok"], true, "{v}");
    assert_eq!(v["samples"], 500);
    gw.stop();
}
