#!/usr/bin/env bash
# The Dockerfile's build stage, as a script: CI runs it too (.ci/run), so the image's build
# commands are exercised on every submission without a Docker engine.
#
#     docker/build.sh OUT_DIR       # builds rig-gateway (release, locked) into OUT_DIR
set -euo pipefail
out="${1:?usage: docker/build.sh OUT_DIR}"
cd "$(dirname "$0")/.."
cargo build --release --locked -p server --bin rig-gateway
mkdir -p "$out"
install -m 0755 "${CARGO_TARGET_DIR:-target}/release/rig-gateway" "$out/rig-gateway"
"$out/rig-gateway" --version
