#!/usr/bin/env python3
"""Python call overhead of emg_hand.Model.predict against the Rust-native call, Table I, at
batch 1 and 16, in one run, pinned to CPU 0 (1 engine thread).

    taskset -c 0 .venv/bin/python bench/py_overhead.py [--iters N]

The native figure comes from crates/emg-cnn/examples/bench_window (built in release by this
script), in its own process; the Python figure from the installed emg_hand package, which must be
a release build for a fair comparison (`pip install ./crates/py-bindings` is one).
"""
import argparse
import json
import pathlib
import subprocess
import time

import numpy as np

import emg_hand

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=200)
    args = ap.parse_args()
    subprocess.run(["cargo", "build", "--release", "--locked", "-p", "emg-cnn", "--example", "bench_window"], check=True, cwd=ROOT)
    exe = ROOT / "target" / "release" / "examples" / "bench_window"
    rng = np.random.default_rng(1)
    # The random Table I weights of bench/peers (run bench/peers/run.sh once to write them), so
    # both sides run the same file.
    f = ROOT / "bench" / "peers" / "out" / "table1.safetensors"
    if not f.exists():
        raise SystemExit(f"{f} is missing: run bench/peers/run.sh first")
    print(f"{'batch':>5} {'native ms/call':>15} {'python ms/call':>15} {'overhead':>9}")
    for batch in (1, 16):
        native = json.loads(subprocess.run([str(exe), "--model", str(f), "--threads", "1", "--batch", str(batch), "--iters", str(args.iters)],
                                           check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
        n_ms = native["median_ms_per_window"] * batch
        model = emg_hand.Model.load(str(f), threads=1, max_batch=batch).native
        x = rng.standard_normal((batch, 200, 8)).astype(np.float32) * 0.1
        if batch == 1:
            x = x[0]
        for _ in range(20):
            model.predict(x)
        ts = []
        for _ in range(args.iters):
            t0 = time.perf_counter()
            model.predict(x)
            ts.append((time.perf_counter() - t0) * 1e3)
        p_ms = float(np.median(ts))
        print(f"{batch:>5} {n_ms:>15.3f} {p_ms:>15.3f} {100 * (p_ms / n_ms - 1):>8.2f}%")


if __name__ == "__main__":
    main()
