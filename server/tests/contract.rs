//! The HTTP contract, checked by a fuzzer nobody here wrote: schemathesis (PyPI) generates
//! requests from `/api/v1/openapi.json` and runs every check it has (no 5xx, status codes,
//! content types, headers and bodies as documented, schema-invalid input refused,
//! schema-valid input accepted, 405s, stateful links) against the real binary. The two
//! allowances, and why, are in tests/schemathesis/schemathesis.toml.

use crate::common::*;

fn schemathesis() -> String {
    let python = std::env::var("RIG_GATEWAY_TEST_PYTHON")
        .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python").to_string());
    let st = std::path::Path::new(&python).with_file_name("schemathesis");
    assert!(st.exists(), "no schemathesis at {}: run ./test.sh, which installs it into .venv", st.display());
    st.display().to_string()
}

#[test]
fn schemathesis_with_every_check_finds_nothing() {
    let dir = temp_dir("contract");
    let gw = Gateway::start(&dir);
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/schemathesis/schemathesis.toml");
    let out = std::process::Command::new(schemathesis())
        .args(["--config-file", config, "run", &format!("{}/api/v1/openapi.json", gw.url)])
        .args(["-H", &format!("Authorization: Bearer {}", gw.token)])
        .args(["--max-examples", "25", "--generation-deterministic", "--no-color", "--request-timeout", "30"])
        .output()
        .expect("run schemathesis");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let tail: String =
        stdout.lines().rev().take(80).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("\n");
    assert!(out.status.success(), "schemathesis found failures:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("passed") && !stdout.contains("failed"), "{tail}");
    assert!(gw.stop().success());
}
