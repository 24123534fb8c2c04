#!/usr/bin/env bash
# emg-cnn vs ONNX Runtime (and PyTorch if it is in .venv) on Table I, side by side.
#   bench/peers/run.sh [--iters N] [--threads 1 2] [--batch N]
set -euo pipefail
cd "$(dirname "$0")/../.."
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r bench/peers/requirements.txt
command -v taskset >/dev/null || { echo "taskset (util-linux) is needed to pin the runs" >&2; exit 1; }
cargo build --release --locked -p emg-cnn --example bench_window
exec .venv/bin/python bench/peers/run.py "$@"
