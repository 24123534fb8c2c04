#!/usr/bin/env bash
# The daemon's real-time figures: release build, default configuration (the hop the daemon
# chooses, the layout of DESIGN.md "Real time on two cores"), simulated subject and hand.
#
#   bench/daemon_latency.sh [SECONDS]        (default 60; the issue's soak is 600)
#   CONDITIONS="quiet load" bench/daemon_latency.sh 600
#   DAEMON_ARGS="--precision int8" bench/daemon_latency.sh 120   (extra daemon options, every run)
#   HOP=20 bench/daemon_latency.sh 600       (the hop of every run but hop100: default auto)
#
# Conditions, one after the other (CONDITIONS picks some; default all):
#   quiet     the daemon alone, SECONDS
#   recorder  a separate `daemon record` process attached for the whole run, SECONDS
#   load      one busy process per core at normal priority (a pure-Python spin loop), SECONDS
#   i2c       EMG board and hand through their I2C drivers on simulated buses, SECONDS / 5 (>= 30 s)
#   hop100    the paper's 100 ms hop, SECONDS / 5 (>= 30 s)
#   slowdown  alone, then one busy process per core from SECONDS / 3 to 2 SECONDS / 3, then
#             alone again: what the automatic hop does while the host slows and recovers
# For each it prints the hop the daemon ran at (its first line), its closing lines (per stage p50 / p99 / p99.9 / max, late
# commands, dropped windows, deadlines per minute, what took the engine's core) and writes the latency histograms to
# bench/out/latency-<condition>.csv and the hop over the run (the first line and each change the
# log view prints) to bench/out/hop-<condition>.csv; at the end bench/out/latency.png plots
# window in -> hand for every condition run and the hop over time (matplotlib, installed into
# .venv when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
short=$(( secs / 5 > 30 ? secs / 5 : 30 ))
conditions=${CONDITIONS:-quiet recorder load i2c hop100}
out=bench/out
mkdir -p "$out"
cargo build --release --locked --bin daemon
bin=./target/release/daemon
cores=$(nproc)

cat > "$out/i2c.toml" <<'EOF'
[source]
kind = "i2c"
[source.i2c]
bus = "sim"
[hal]
kind = "i2c"
bus = "sim"
EOF

read -r -a daemon_args <<< "${DAEMON_ARGS:-}"
hop=${HOP:-auto}
run() { # name seconds extra-args...
  local name=$1 s=$2
  shift 2
  echo "== $name: $s s, $* ${daemon_args[*]}"
  "$bin" --sim --quiet --duration "$s" --instance "bench_$name" --latency-out "$out/latency-$name.csv" "$@" "${daemon_args[@]}" > "$out/$name.log" 2> "$out/$name.err" || { cat "$out/$name.err"; return 1; }
  grep -m1 -E "^hop " "$out/$name.err" || true
  grep -E "^(stopped|engine|per stage|deadlines|what took|automatic hop)" "$out/$name.log"
  # The hop over time: the start (its first line), then each change the log view printed.
  {
    echo "seconds,hop_ms"
    sed -n -E '0,/^hop /s/^hop ([0-9.]+) ms.*/0,\1/p' "$out/$name.err"
    sed -n -E 's/^automatic hop at ([0-9]+) s: hop [0-9]+ samples from sample [0-9]+ \(([0-9.]+) ms\).*/\1,\2/p' "$out/$name.log"
    echo "$s,"
  } > "$out/hop-$name.csv"
  grep -E "^real time" "$out/$name.err" || true
}

for c in $conditions; do
  case $c in
    quiet) run quiet "$secs" --hop "$hop" ;;
    recorder)
      ( sleep 2; "$bin" record --instance bench_recorder --out "$out/recorder.mcap" --duration "$((secs - 4))" > "$out/recorder-record.log" 2>&1 ) &
      rec=$!
      run recorder "$secs" --hop "$hop"
      wait "$rec" && echo "   recorder: $(tail -n 1 "$out/recorder-record.log")"
      ;;
    load)
      hogs=()
      for _ in $(seq "$cores"); do
        python3 -c 'while True: pass' &
        hogs+=($!)
      done
      run load "$secs" --hop "$hop" || true
      kill "${hogs[@]}" 2>/dev/null || true
      wait "${hogs[@]}" 2>/dev/null || true
      ;;
    i2c) run i2c "$short" --hop "$hop" --config "$out/i2c.toml" ;;
    hop100) run hop100 "$short" --hop 200 ;;
    slowdown)
      (
        sleep "$((secs / 3))"
        hogs=()
        for _ in $(seq "$cores"); do
          python3 -c 'while True: pass' &
          hogs+=($!)
        done
        sleep "$((secs / 3))"
        kill "${hogs[@]}" 2>/dev/null || true
      ) &
      slow=$!
      run slowdown "$secs" --hop "$hop" || true
      wait "$slow" 2>/dev/null || true
      ;;
    *) echo "unknown condition $c (quiet recorder load i2c hop100 slowdown)" >&2; exit 2 ;;
  esac
done

py=.venv/bin/python
[ -x "$py" ] || python3 -m venv .venv
"$py" -c 'import matplotlib' 2>/dev/null || "$py" -m pip install --quiet --disable-pip-version-check matplotlib
"$py" bench/latency_plot.py "$out/latency.png" $(for c in $conditions; do echo "$out/latency-$c.csv"; done)
echo "hop over time: $(for c in $conditions; do echo -n "$out/hop-$c.csv "; done)"
echo "histogram: $out/latency.png"
