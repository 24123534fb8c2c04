#!/usr/bin/env bash
# Does a recorder that joins and leaves stall the control path? iceoryx2's send() maps the new
# subscriber's memory when the set of subscribers changes, on the publisher's (a stage's) thread.
#   bench/subscriber_churn.sh [SECONDS] [HOP]      (defaults 60, 20 = the 10 ms hop)
# Runs the daemon twice per pass, alternately: alone, and with a separate `daemon record` process
# joining every 2 s and leaving after 1 s (all six services, so every stage's publisher sees the
# change). Two passes, so that each variant runs twice on this shared machine. Prints the
# daemon's closing line (p50, p99, p99.9, max, misses, drops) for each run.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
hop=${2:-20}
cargo build --release --locked --bin daemon >&2
bin=./target/release/daemon
out=$(mktemp -d)
run() { # $1 = label, $2 = churn (0/1)
  local inst="churn_$$_$1"
  $bin --sim --quiet --hop "$hop" --threads 2 --duration "$secs" --instance "$inst" > "$out/$1.log" &
  local d=$!
  local joins=0
  if [ "$2" = 1 ]; then
    sleep 2
    while kill -0 "$d" 2>/dev/null; do
      $bin record --out "$out/rec.mcap" --duration 1 --instance "$inst" > /dev/null 2>&1 || true
      joins=$((joins + 1))
      sleep 1
    done
  fi
  wait "$d"
  echo "$1 (recorder joins: $joins): $(tail -n 2 "$out/$1.log")"
}
for pass in 1 2; do
  run "alone-$pass" 0
  run "churn-$pass" 1
done
rm -rf "$out"
