#!/usr/bin/env bash
# The hostile-input fuzz harnesses at a high case count, in release (stable Rust, seeded, so a
# failure reproduces): weights files, MCAP sessions, configuration files and IPC payloads.
#   bench/fuzz.sh [CASES]        (default 250000 per harness: 1,000,000 inputs in all)
# Each harness prints its count; any panic, abort or hang fails the run.
set -euo pipefail
cd "$(dirname "$0")/.."
cases=${1:-250000}
export EMG_FUZZ_CASES=$cases
run() { # package test-binary filter
  echo "== $1 $2 $3 ($cases cases)"
  /usr/bin/time -f "   %e s, max RSS %M KiB" timeout 1800 cargo test --release --locked -q -p "$1" --test "$2" "$3" -- --nocapture 2>&1 | grep -E "fuzz|cases|passed|failed|panicked|s, max RSS" || { echo "FAILED: $1 $2 $3"; exit 1; }
}
run emg-cnn hostile fuzz_mutated_tiny_model_never_panics
run emg-io mcap_integrity fuzzed_files_never_panic_and_never_pass_as_intact
run daemon fuzz_config mutated_configuration_files_are_refused_or_usable_never_a_panic
run daemon fuzz_payloads arbitrary_payloads_are_refused_or_handled_never_a_panic
