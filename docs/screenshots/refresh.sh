#!/usr/bin/env bash
# Refreshes the dashboard's screenshots that README.md shows ("The dashboard"): runs the
# dashboard's browser test (server/tests/browser.rs driving tests/browser/dashboard.py in
# Debian's Chromium against the real binary) with RIG_GATEWAY_DOCS_SHOTS set, which makes it
# write the pictures here as well, cut and reduced to 128 colours. Needs what ./test.sh
# installs (the .venv with axe-core, chromium); run ./test.sh once first on a new machine.
set -euo pipefail
cd "$(dirname "$0")/../.."
export RIG_GATEWAY_TEST_PYTHON="$PWD/.venv/bin/python"
export RIG_GATEWAY_DOCS_SHOTS="$PWD/docs/screenshots"
# The compiler test.sh builds with (clippy-driver as the workspace's rustc), so that its
# build is reused rather than redone.
driver="$(rustc --print sysroot)/bin/clippy-driver"
if [ -x "$driver" ]; then
  export RUSTC_WORKSPACE_WRAPPER="$driver"
  export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
fi
cargo test --release --workspace --locked --test e2e -- \
  browser::a_student_and_an_instructor_use_the_dashboard_in_chromium --exact
ls -l docs/screenshots/*.png
