#!/usr/bin/env python3
"""How fragile a model is to each change between sittings: one held-out repetition of one
simulated subject, window accuracy and loss of the PyTorch copy of the file with each session
augmentation of emg_hand.augment applied alone (at its default size).

    .venv/bin/python models/augment_sensitivity.py [MODEL] [--subject 3] [--windows 384]
"""
import argparse
from typing import Dict, Tuple

import numpy as np
import torch

from emg_hand import Model, simulate
from emg_hand.augment import SessionAugment
from emg_hand.training.net import SpecNet
from emg_hand.training.windows import windows_of

#: Each augmentation alone, at the size the recipe trains with.
CONDITIONS = {"none": {}, "rotation": dict(rotation_sd=0.12), "chan gain": dict(channel_gain_sd=0.1), "global gain": dict(global_gain_sd=0.1),
              "noise": dict(noise_mv=0.006), "mains": dict(mains_mv=0.03)}


def sensitivity(model: Model, subject: int = 3, windows: int = 384) -> Dict[str, Tuple[float, float]]:
    """Accuracy and loss of `model` on `windows` windows of `subject`'s third repetition, as
    recorded and under each augmentation alone."""
    spec = model.spec
    net = SpecNet(spec, dropout=0.3, input_scale=10.0)
    net.load_engine(model)
    net.eval()
    d, l, r = simulate(subject_seed=subject, session_seed=subject, reps=3, hold_s=20.0, rest_s=2.0,
                       sample_rate_hz=float(spec["sample_rate_hz"]), channels=spec["input"]["channels"])
    t = spec["input"]["time"]
    w = windows_of(d, l.astype(np.int64), r == 2, t, t)
    x, y = w.batch(np.random.default_rng(0).permutation(len(w))[:windows])
    off = dict(rotation_sd=0.0, channel_gain_sd=0.0, global_gain_sd=0.0, noise_mv=0.0, mains_mv=0.0, p=1.0)
    out = {}
    with torch.no_grad():
        for name, c in CONDITIONS.items():
            a = SessionAugment(sample_rate_hz=float(spec["sample_rate_hz"]), **{**off, **c})
            logits = net(a(x, torch.Generator().manual_seed(0)))
            out[name] = (float((logits.argmax(1) == y).float().mean()), float(torch.nn.functional.cross_entropy(logits, y)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", nargs="?", default="models/table1-sim.safetensors")
    ap.add_argument("--subject", type=int, default=3)
    ap.add_argument("--windows", type=int, default=384)
    args = ap.parse_args()
    torch.set_num_threads(1)
    for name, (acc, loss) in sensitivity(Model.load(args.model), args.subject, args.windows).items():
        print(name, acc, loss)


if __name__ == "__main__":
    main()
