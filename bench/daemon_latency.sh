#!/usr/bin/env bash
# End-to-end latency of the running daemon (last sample of a window in -> command out) at the
# 10 ms and 100 ms hops, over N seconds each, with the simulated subject and hand.
#   bench/daemon_latency.sh [SECONDS]      (default 60; the issue's soak is 600)
# Prints the daemon's closing line for each hop: p50, p99, p99.9, max, deadline misses, dropped
# windows, lost chunks, and the iceoryx2 delivery latency.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
cargo build --release --locked --bin daemon
for hop in 20 200; do
  threads=2
  echo "== hop $hop samples ($((hop / 2)) ms), $secs s, $threads engine threads"
  ./target/release/daemon --sim --quiet --hop "$hop" --threads "$threads" --duration "$secs" --instance "bench_$hop" | tail -n 2
done
