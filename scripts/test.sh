#!/usr/bin/env bash
# Runs every test of the project, Rust and Python, on a fresh machine: it installs what the tests
# need (Python packages into ./.venv) and then runs them. CI calls exactly this (.ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements-test.txt

echo "== cargo test (workspace)"
cargo test --workspace --locked

echo "== hand-hal builds without std (drivers only) and with the Linux backend"
cargo build --locked -p hand-hal --no-default-features
cargo build --locked -p hand-hal --features linux --examples

echo "== pytest"
.venv/bin/python -m pytest -q tests/python
