#!/usr/bin/env python3
"""Side-by-side Table I latency: emg-cnn vs ONNX Runtime (and PyTorch, if installed).

    bench/peers/run.sh            # installs the peers into .venv, builds, runs this

Makes random Table I weights (seed 1), writes them to our safetensors format and to an ONNX
file, then times each engine on the same fixed window, in separate processes pinned with
taskset (1 thread on CPU 0; 2 threads on CPUs 0-1), batch 1, and prints one table: median and
p99 per window and the ratio to ONNX Runtime at the same thread count. It also checks that
every engine gives the same probabilities, so the race is between equal models.
"""
import argparse
import json
import math
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
OUT = ROOT / "bench" / "peers" / "out"
KERNELS = [64, 32, 16, 8, 4, 2]
T, C, F = 200, 8, 512


def same_pads(n, k, s):
    out = math.ceil(n / s)
    total = max((out - 1) * s + k - n, 0)
    return out, total // 2, total - total // 2


def table1_spec():
    layers = [{"type": "conv1d", "filters": F, "kernel": k, "stride": 2, "padding": "same", "activation": "relu"} for k in KERNELS]
    layers += [{"type": "flatten"}, {"type": "dropout"}, {"type": "dense", "units": 64, "activation": "relu"},
               {"type": "dropout"}, {"type": "dense", "units": 15, "activation": "none"}, {"type": "softmax"}]
    names = ["Thumb", "Index", "Middle", "Ring", "Little", "Thumb-Index", "Thumb-Middle", "Thumb-Ring", "Thumb-Little",
             "Hand Close", "Index-Middle", "Middle-Ring", "Ring-Little", "Index-Middle-Ring", "Middle-Ring-Little"]
    return {"input": {"time": T, "channels": C}, "sample_rate_hz": 2000.0, "units": "mV", "class_names": names, "layers": layers}


def random_weights(seed=1):
    rng = np.random.default_rng(seed)
    tensors, cin = {}, C
    for i, k in enumerate(KERNELS):
        lim = math.sqrt(6.0 / (k * cin + k * F))
        tensors[f"layers.{i}.weight"] = rng.uniform(-lim, lim, (k, cin, F)).astype(np.float32)
        tensors[f"layers.{i}.bias"] = rng.uniform(-0.05, 0.05, F).astype(np.float32)
        cin = F
    for i, (fin, fout) in [(8, (2048, 64)), (10, (64, 15))]:
        lim = math.sqrt(6.0 / (fin + fout))
        tensors[f"layers.{i}.weight"] = rng.uniform(-lim, lim, (fin, fout)).astype(np.float32)
        tensors[f"layers.{i}.bias"] = rng.uniform(-0.05, 0.05, fout).astype(np.float32)
    return tensors


def write_ours(tensors, path):
    from safetensors.numpy import save_file
    save_file(tensors, str(path), metadata={"emg_cnn.format": "1", "emg_cnn.spec": json.dumps(table1_spec())})


def write_onnx(tensors, path):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []
    x = "x"
    nodes.append(helper.make_node("Transpose", [x], ["x_nct"], perm=[0, 2, 1]))
    cur, n = "x_nct", T
    for i, k in enumerate(KERNELS):
        out, left, right = same_pads(n, k, 2)
        w = np.ascontiguousarray(tensors[f"layers.{i}.weight"].transpose(2, 1, 0))  # [out, in, k]
        inits += [numpy_helper.from_array(w, f"w{i}"), numpy_helper.from_array(tensors[f"layers.{i}.bias"], f"b{i}")]
        nodes.append(helper.make_node("Conv", [cur, f"w{i}", f"b{i}"], [f"c{i}"], kernel_shape=[k], strides=[2], pads=[left, right]))
        nodes.append(helper.make_node("Relu", [f"c{i}"], [f"r{i}"]))
        cur, n = f"r{i}", out
    nodes.append(helper.make_node("Transpose", [cur], ["ntc"], perm=[0, 2, 1]))  # channels-last flatten
    inits.append(numpy_helper.from_array(np.array([-1, n * F], dtype=np.int64), "flat_shape"))
    nodes.append(helper.make_node("Reshape", ["ntc", "flat_shape"], ["flat"]))
    for j, (i, act) in enumerate([(8, True), (10, False)]):
        inits += [numpy_helper.from_array(tensors[f"layers.{i}.weight"], f"dw{j}"), numpy_helper.from_array(tensors[f"layers.{i}.bias"], f"db{j}")]
        src = "flat" if j == 0 else "d0r"
        nodes.append(helper.make_node("Gemm", [src, f"dw{j}", f"db{j}"], [f"d{j}"]))
        if act:
            nodes.append(helper.make_node("Relu", [f"d{j}"], [f"d{j}r"]))
    nodes.append(helper.make_node("Softmax", ["d1"], ["probs"], axis=-1))
    graph = helper.make_graph(nodes, "table1", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", T, C])],
                              [helper.make_tensor_value_info("probs", TensorProto.FLOAT, ["N", 15])], initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def fixed_window(batch=1):
    # The same formula as crates/emg-cnn/examples/bench_window.rs, so outputs can be compared.
    i = np.arange(T * C * batch, dtype=np.int64)
    return (((i * 7919) % 2003).astype(np.float32) / np.float32(2003.0) - np.float32(0.5)).reshape(batch, T, C)


def summarise(ms):
    ms = sorted(ms)
    return {"median_ms_per_window": ms[len(ms) // 2], "p99_ms_per_window": ms[min(len(ms), math.ceil(len(ms) * 0.99)) - 1]}


def worker_ort(args):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads[0]
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(args.model, so, providers=["CPUExecutionProvider"])
    x = fixed_window(args.batch)
    for _ in range(args.warmup):
        y = sess.run(None, {"x": x})[0]
    ms = []
    for _ in range(args.iters):
        t0 = time.perf_counter()
        y = sess.run(None, {"x": x})[0]
        ms.append((time.perf_counter() - t0) * 1e3 / args.batch)
    print(json.dumps({"engine": f"onnxruntime {ort.__version__}", **summarise(ms), "out0": float(y[0, 0])}))


def worker_torch(args):
    import torch
    import torch.nn.functional as Fn
    torch.set_num_threads(args.threads[0])
    from safetensors.numpy import load_file
    t = {k: torch.from_numpy(v) for k, v in load_file(args.model).items()}
    ws = [t[f"layers.{i}.weight"].permute(2, 1, 0).contiguous() for i in range(6)]

    def fwd(x):
        x = x.transpose(1, 2)
        n = T
        for i, k in enumerate(KERNELS):
            out, left, right = same_pads(n, k, 2)
            x = Fn.relu(Fn.conv1d(Fn.pad(x, (left, right)), ws[i], t[f"layers.{i}.bias"], stride=2))
            n = out
        x = x.transpose(1, 2).reshape(x.shape[0], -1)
        x = Fn.relu(x @ t["layers.8.weight"] + t["layers.8.bias"])
        return torch.softmax(x @ t["layers.10.weight"] + t["layers.10.bias"], -1)

    x = torch.from_numpy(fixed_window(args.batch))
    with torch.inference_mode():
        for _ in range(args.warmup):
            y = fwd(x)
        ms = []
        for _ in range(args.iters):
            t0 = time.perf_counter()
            y = fwd(x)
            ms.append((time.perf_counter() - t0) * 1e3 / args.batch)
    print(json.dumps({"engine": f"pytorch {torch.__version__} eager", **summarise(ms), "out0": float(y[0, 0])}))


def pinned(threads):
    return ["taskset", "-c", "0" if threads == 1 else f"0-{threads - 1}"]


def run_json(cmd):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])



def bench_window() -> pathlib.Path:
    """The release `bench_window` example where cargo puts it (CARGO_TARGET_DIR and
    build.target-dir included); without it the table would hold only the peers, so it stops."""
    meta = json.loads(subprocess.run(["cargo", "metadata", "--format-version", "1", "--no-deps", "--offline"], cwd=ROOT, check=True, capture_output=True, text=True).stdout)
    exe = pathlib.Path(meta["target_directory"]) / "release" / "examples" / "bench_window"
    if not exe.is_file():
        sys.exit(f"{exe} is not built: run `cargo build --release --locked -p emg-cnn --example bench_window` (bench/peers/run.sh does) and try again")
    return exe

def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--worker", choices=["ort", "torch"], help=argparse.SUPPRESS)
    ap.add_argument("--model", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        {"ort": worker_ort, "torch": worker_torch}[args.worker](args)
        return

    OUT.mkdir(parents=True, exist_ok=True)
    tensors = random_weights()
    ours, onnx_path = OUT / "table1.safetensors", OUT / "table1.onnx"
    write_ours(tensors, ours)
    write_onnx(tensors, onnx_path)
    exe = bench_window()
    try:
        import torch  # noqa: F401
        have_torch = True
    except ImportError:
        have_torch = False

    common = ["--iters", str(args.iters), "--warmup", str(args.warmup), "--threads"]
    rows = []
    for th in args.threads:
        ort_row = run_json(pinned(th) + [sys.executable, __file__, "--worker", "ort", "--model", str(onnx_path), "--batch", str(args.batch)] + common + [str(th)])
        # Every emg-cnn path this machine runs: f32 on faer and AVX-512, bf16 on AMX, on
        # AVX512_BF16 and on AVX-512F (bf16 weights, f32 FMAs), int8 on AVX512_VNNI and on AVX2. A path the
        # CPU lacks is refused by the example: skipped.
        group = []
        for kernel, precision in [("faer", "f32"), ("avx2", "f32"), ("avx2", "bf16"), ("avx512", "f32"), ("amx", "bf16"), ("avx512", "bf16"), ("avx512bf16", "bf16"), ("avx512vnni", "int8"), ("avx2int8", "int8")]:
            cmd = pinned(th) + [str(exe), "--model", str(ours), "--batch", str(args.batch), "--kernel", kernel, "--precision", precision]
            try:
                row = run_json(cmd + common + [str(th)])
            except subprocess.CalledProcessError:
                continue
            row["engine"] = f"emg-cnn {kernel} {precision}"
            group.append(row)
        group.append(ort_row)
        if have_torch:
            group.append(run_json(pinned(th) + [sys.executable, __file__, "--worker", "torch", "--model", str(ours), "--batch", str(args.batch)] + common + [str(th)]))
        for r in group:
            r["threads"] = th
            r["ratio"] = ort_row["median_ms_per_window"] / r["median_ms_per_window"]
            # bf16 and int8 round weights and activations: their outputs differ at the percent level.
            tol = 5e-2 if r.get("precision") in ("bf16", "int8") else 1e-5
            if abs(r["out0"] - ort_row["out0"]) > tol * max(1.0, abs(ort_row["out0"])):
                raise SystemExit(f"{r['engine']} gives p[0] = {r['out0']}, ONNX Runtime {ort_row['out0']}: models differ")
        rows += group

    print(f"Table I, f32 (emg-cnn also bf16 and int8), batch {args.batch}, {args.iters} timed runs each, pinned with taskset; "
          f"ratio = ONNX Runtime median / engine median (higher is faster)")
    print(f"{'engine':<28} {'threads':>7} {'median ms':>10} {'p99 ms':>8} {'ratio':>6}")
    for r in rows:
        print(f"{r['engine']:<28} {r['threads']:>7} {r['median_ms_per_window']:>10.3f} {r['p99_ms_per_window']:>8.3f} {r['ratio']:>6.2f}")


if __name__ == "__main__":
    main()
