#!/usr/bin/env python3
"""How close training Table I in PyTorch runs to what this CPU multiplies: one training step
(forward, backward, Adam) of a batch of raw windows, and a forward pass alone, against a plain
f32 matrix product of the same threads, in one run. The answer to "would a faster training loop
buy the CPU minutes the model card's targets need?": the ratio is what a faster loop could win
at most.

    .venv/bin/python bench/train_throughput.py [--threads 2] [--batch 128] [--iters 7]

Run it on a machine doing nothing else (no build, no training beside it). Medians of --iters
timed repetitions after two untimed ones. FLOPs are counted from the model's own layer shapes
(one multiply-add, 2 FLOPs, per weight use); a training step is counted as three forward passes (the usual
estimate: the backward pass computes the gradients of both inputs and weights).
"""
import argparse
import pathlib
import time

import numpy as np
import torch
import torch.nn.functional as F

from emg_hand import Model
from emg_hand.training.net import SpecNet

ROOT = pathlib.Path(__file__).resolve().parents[1]


def median_seconds(f, iters):
    f()
    f()
    ts = []
    for _ in range(iters):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def forward_flops(net, x):
    """FLOPs of one window's forward pass, counted by hooks on the conv and dense layers."""
    total = 0

    def hook(mod, inp, out):
        nonlocal total
        if isinstance(mod, torch.nn.Conv1d):
            total += 2 * out.shape[-1] * mod.out_channels * (mod.in_channels // mod.groups) * mod.kernel_size[0]
        elif isinstance(mod, torch.nn.Linear):
            total += 2 * mod.in_features * mod.out_features

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, (torch.nn.Conv1d, torch.nn.Linear))]
    with torch.no_grad():
        net(x[:1])
    for h in hs:
        h.remove()
    return total


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(ROOT / "models" / "table1-sim.safetensors"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--iters", type=int, default=7)
    ap.add_argument("--matmul", type=int, default=2048, help="side of the square f32 matrix product")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    n = args.matmul
    a, b = torch.randn(n, n), torch.randn(n, n)
    mm = median_seconds(lambda: a @ b, 3 * args.iters)
    mm_rate = 2 * n**3 / mm / 1e9

    m = Model.load(args.model)
    net = SpecNet(m.spec, dropout=0.1, input_scale=10.0)
    net.load_engine(m)
    t, c = m.spec["input"]["time"], m.spec["input"]["channels"]
    x = torch.randn(args.batch, t, c) * 0.05
    y = torch.randint(0, len(m.class_names), (args.batch,))
    fl = forward_flops(net, x)
    opt = torch.optim.Adam(net.parameters(), lr=1e-6)

    def step():
        opt.zero_grad(set_to_none=True)
        F.cross_entropy(net(x), y).backward()
        opt.step()

    net.train()
    st = median_seconds(step, args.iters)
    net.eval()
    with torch.no_grad():
        fw = median_seconds(lambda: net(x), args.iters)
    train_rate = 3 * fl * args.batch / st / 1e9
    fwd_rate = fl * args.batch / fw / 1e9
    print(f"threads {args.threads}, batch {args.batch}, torch {torch.__version__}")
    print(f"f32 matmul {n}^3:        {mm_rate:7.1f} GFLOP/s")
    print(f"forward, {fl / 1e9:.3f} GFLOP/window: {args.batch / fw:7.1f} windows/s  {fwd_rate:7.1f} GFLOP/s  ({fwd_rate / mm_rate:.0%} of the matmul)")
    print(f"training step (~3x):    {args.batch / st:7.1f} windows/s  {train_rate:7.1f} GFLOP/s  ({train_rate / mm_rate:.0%} of the matmul)")


if __name__ == "__main__":
    main()
