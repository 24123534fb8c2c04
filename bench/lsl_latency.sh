#!/usr/bin/env bash
# Latency added by LSL at the 10 ms hop: a pylsl outlet (crates/daemon/tests/lsl_peer.py) of
# 8-channel EMG-like noise at 2 kHz, pushed in 10 ms chunks each stamped with its push time,
# into the daemon's LSL source (`--lsl-name`, `--hop 20`). The daemon's closing "LSL:" line
# gives "push -> read latency": the newest sample's LSL timestamp (its push) to the read that
# delivered it to the source stage, which publishes it as the window's input at once.
#   bench/lsl_latency.sh [SECONDS]          (PROFILE=release for a release build)
# Needs .venv with pylsl (./scripts/test.sh, or .venv/bin/pip install pylsl==1.18.6).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
lib=$(.venv/bin/python -c 'import pylsl, os; print(os.path.join(os.path.dirname(pylsl.__file__), "lib", "liblsl.so"))')
flags=()
dir=debug
if [ "${PROFILE:-dev}" = release ]; then flags=(--release); dir=release; fi
cargo build "${flags[@]}" --quiet --bin daemon
name="emg-hand-latency-$$"
start=$(mktemp)
.venv/bin/python crates/daemon/tests/lsl_peer.py outlet --name "$name" --duration $((secs + 30)) --start-out "$start" 2>/dev/null &
peer=$!
trap 'kill $peer 2>/dev/null || true; rm -f "$start"' EXIT
EMG_HAND_LIBLSL="$lib" "target/$dir/daemon" \
  --lsl-name "$name" --hop 20 --duration "$secs" --quiet --instance "lsl_latency_$$" 2>&1 | grep -v ' INFO| ' | grep -v '^t='
