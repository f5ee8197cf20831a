#!/usr/bin/env bash
# Runs every check and test of the workspace. Installs what the tests need first.
set -euo pipefail
cd "$(dirname "$0")"
start=$SECONDS

if ! command -v cargo >/dev/null; then
  echo "cargo not found: install Rust (https://rustup.rs) first" >&2
  exit 1
fi
rustup component add rustfmt clippy >/dev/null 2>&1 || true

# Python clients nobody here wrote (from PyPI) in a local venv: eclipse-zenoh and websockets
# for the interop tests, mcap (Foxglove's reader) for the MCAP export, schemathesis for the
# API contract test, Playwright (its driver only: it drives Debian's /usr/bin/chromium, never
# a downloaded browser) for the dashboard test; an LTI 1.3 platform (lti1p3platform) and an
# OpenID provider (oidc-provider-mock) for the classes' tests; and the repository's own Python client
# (clients/python, editable, with pandas and matplotlib) with mypy to check its types.
# Debian's packages the tests drive: chromium (the dashboard), nginx and caddy (the reverse
# proxies of deploy/), systemd's systemd-analyze (the unit as shipped), jq (the README's
# blocks use it), curl, and the cameras' real sources: ffmpeg (an MJPEG-over-HTTP camera with
# its test pattern) and GStreamer's RTSP server with x264 (an RTSP camera with H.264), which
# tests/camera/rtsp_server.py runs with Debian's python3-gi.
need=()
[ -x /usr/bin/chromium ] || need+=(chromium)
[ -x /usr/sbin/nginx ] || need+=(nginx-light)
[ -x /usr/bin/caddy ] || need+=(caddy)
command -v systemd-analyze >/dev/null || need+=(systemd)
command -v jq >/dev/null || need+=(jq)
command -v curl >/dev/null || need+=(curl)
command -v ffmpeg >/dev/null || need+=(ffmpeg)
/usr/bin/python3 -c 'import gi; gi.require_version("GstRtspServer", "1.0"); from gi.repository import GstRtspServer' 2>/dev/null \
  && gst-inspect-1.0 x264enc >/dev/null 2>&1 && gst-inspect-1.0 rtph264pay >/dev/null 2>&1 \
  || need+=(python3-gi gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-plugins-ugly gstreamer1.0-tools)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "== installing Debian's ${need[*]} for the tests"
    # Installed, not started: no package's service may take a port here.
    printf '#!/bin/sh\nexit 101\n' >/usr/sbin/policy-rc.d && chmod +x /usr/sbin/policy-rc.d
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >/dev/null \
      || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >/dev/null; }
    rm -f /usr/sbin/policy-rc.d
  else
    echo "the tests need Debian's ${need[*]}: sudo apt-get install ${need[*]}" >&2
    exit 1
  fi
fi
if [ ! -x .venv/bin/python ] \
  || ! .venv/bin/python -c 'import zenoh, websockets, schemathesis, playwright, mcap, mypy, rig_gateway, pandas, matplotlib, json5, yaml, lti1p3platform, oidc_provider_mock' 2>/dev/null; then
  echo "== creating .venv for the Python interop, contract and client tests"
  python3 -m venv .venv
  .venv/bin/pip install -q --disable-pip-version-check \
    'eclipse-zenoh~=1.10.0' 'websockets>=13,<18' 'schemathesis==4.32.5' 'playwright==1.58.0' \
    'mcap==1.3.0' 'mypy==2.4.1' 'pandas-stubs' 'json5' 'pyyaml' -e './clients/python[pandas,plot]' \
    'lti1p3platform==0.1.8' 'oidc-provider-mock==0.3.4'
fi
# axe-core, the accessibility checker the dashboard test runs on every page, from the npm
# registry (its tarball, pinned by hash; no npm needed), into the venv.
axe_version=4.14.1
axe_sha256=e6b0ce02b84d892e2e33e403485e7f3d6c29e2be6df65daf44d89ba564139745
if ! grep -qs "axe v$axe_version" .venv/share/axe-core/axe.min.js; then
  echo "== fetching axe-core $axe_version from the npm registry"
  curl -sSfL --retry 3 -o .venv/axe-core.tgz "https://registry.npmjs.org/axe-core/-/axe-core-$axe_version.tgz"
  echo "$axe_sha256  .venv/axe-core.tgz" | sha256sum -c --quiet
  mkdir -p .venv/share/axe-core
  tar xzf .venv/axe-core.tgz -C .venv/share/axe-core --strip-components=1 package/axe.min.js package/LICENSE
  rm .venv/axe-core.tgz
fi
export RIG_GATEWAY_TEST_PYTHON="$PWD/.venv/bin/python"

# Tests that cannot run on this machine fail, unless RIG_GATEWAY_ALLOW_SKIP=1 lets them skip
# (a developer's machine without root); the skipped ones are listed at the end.
skipped="${CARGO_TARGET_DIR:-target}/tmp/skipped-tests.txt"
rm -f "$skipped"

echo "== cargo fmt --check (set-up took $((SECONDS - start)) s)"
cargo fmt --all -- --check
echo "== cargo clippy -D warnings, in the release build of every target"
# One build for everything: the tests run the release binary, the artefact that ships, so
# `cargo run --release` and the Dockerfile's build reuse what this compiled (the
# dependencies are built once, not once per profile; see BENCHMARKS.md, "Build and CI time").
# clippy-driver is the workspace's compiler: the lints run in that very build (`cargo
# clippy` would compile every dependency again in check mode). Dependencies are built by
# plain rustc, as with `cargo clippy`.
driver="$(rustc --print sysroot)/bin/clippy-driver"
if [ -x "$driver" ]; then
  export RUSTC_WORKSPACE_WRAPPER="$driver"
  export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
  cargo test --release --workspace --all-targets --locked --no-run
else
  cargo clippy --release --workspace --all-targets --locked -- -D warnings
fi
echo "== cargo test --release (set-up and build took $((SECONDS - start)) s)"
# The tests' data directories (databases, reserve files, browsers' profiles: tens of MB each,
# a few GB a run) go under one directory of this run's, removed when every test passed and
# kept, named, when one failed.
scratch="$(mktemp -d "${TMPDIR:-/tmp}/rig-gw-tests.XXXXXX")"
TMPDIR="$scratch" cargo test --release --workspace --locked \
  || { echo "== a test failed; its data directory is under $scratch" >&2; exit 1; }
rm -rf "$scratch" || echo "warning: could not remove $scratch" >&2
echo "== all tests passed in $((SECONDS - start)) s"
if [ -s "$skipped" ]; then
  echo "== SKIPPED (RIG_GATEWAY_ALLOW_SKIP=1):"
  cat "$skipped"
fi
