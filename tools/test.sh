#!/usr/bin/env bash
# The test command: unit, property, integration and CLI tests, plus one pass of every bench.
#
# The CAN interop test (tests/can_interop.rs) runs the python-can/canopen drive emulator
# in tools/hil/, the marker tracker test (tests/tracker.rs) runs tools/tracker/ on OpenCV,
# and the dVRK streamer stand-in tests (tests/dvrk_standin.rs) run tools/hil/dvrk_streamer.py
# (stdlib only), so this script first makes (once) a venv with the pinned packages at
# target/hil-venv and passes its interpreter on as INTERSYNC_HIL_PYTHON. Arguments go to
# `cargo test --all-targets`; without arguments the seqlock's loom model test runs after
# it, in its own cfg and target directory (target/loom).
set -euo pipefail
cd "$(dirname "$0")/.."

HIL_REQUIREMENTS="python-can==4.6.1 canopen==2.4.1 pyserial==3.5 opencv-python-headless==4.12.0.88 numpy==2.2.6"
venv="${CARGO_TARGET_DIR:-target}/hil-venv"
stamp="$venv/.intersync-requirements"

if [[ ! -x "$venv/bin/python" || "$(cat "$stamp" 2>/dev/null)" != "$HIL_REQUIREMENTS" ]]; then
  echo "tools/test.sh: setting up $venv ($HIL_REQUIREMENTS)" >&2
  rm -rf "$venv"
  mkdir -p "$(dirname "$venv")"
  if ! python3 -m venv "$venv"; then
    rm -rf "$venv"
    echo "tools/test.sh: \`python3 -m venv\` failed; install python3-venv (Debian) and retry" >&2
    exit 1
  fi
  # shellcheck disable=SC2086 # the requirement list is split on purpose
  if ! "$venv/bin/python" -m pip install --quiet --disable-pip-version-check $HIL_REQUIREMENTS; then
    rm -rf "$venv"
    echo "tools/test.sh: pip install $HIL_REQUIREMENTS failed" >&2
    exit 1
  fi
  echo "$HIL_REQUIREMENTS" >"$stamp"
fi

INTERSYNC_HIL_PYTHON="$(cd "$venv" && pwd)/bin/python"
export INTERSYNC_HIL_PYTHON
cargo test --all-targets "$@"
if [[ $# -eq 0 ]]; then
  RUSTFLAGS="--cfg loom" CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}/loom" \
    cargo test --lib seqlock::loom_model
fi
