#!/usr/bin/env bash
# Runs every test of the project, Rust and Python, on a fresh machine: it installs what the tests
# need (Python packages into ./.venv, the emg_hand package built from crates/py-bindings) and then
# runs them. CI calls exactly this (.ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements-test.txt

# One full build, not an edit loop: incremental caches would only double the disk a test build
# takes (3.7 GB of 10 GB measured), and a machine with little free disk fails to link.
export CARGO_INCREMENTAL=${CARGO_INCREMENTAL:-0}

echo "== rustfmt and clippy (every target: libraries, binaries, tests, benches, examples; warnings are errors)"
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== cargo test (workspace; the Python bindings are tested through pytest below)"
cargo test --workspace --locked --exclude py-bindings
echo "== the bindings' own Rust unit tests (layout mapping)"
cargo test --locked -p py-bindings --lib

echo "== hand-hal builds without std (drivers only) and with the Linux backend"
cargo build --locked -p hand-hal --no-default-features
cargo build --locked -p hand-hal --features linux --examples

echo "== build the emg_hand Python package into .venv (cargo says when it waits for another build of target/)"
VIRTUAL_ENV="$root/.venv" .venv/bin/maturin develop --locked -m crates/py-bindings/Cargo.toml

echo "== pytest"
.venv/bin/python -m pytest -q tests/python crates/py-bindings/tests
