#!/usr/bin/env python3
"""How fragile a model is to each change between sittings: one held-out repetition of one
simulated subject, window accuracy and loss of the PyTorch copy of the file with each session
augmentation of emg_hand.augment applied alone (at its default size).

    .venv/bin/python models/augment_sensitivity.py [MODEL]
"""
import sys

import numpy as np, torch
from emg_hand import Model, simulate
from emg_hand.training.net import SpecNet
from emg_hand.training.windows import windows_of
from emg_hand.augment import SessionAugment
torch.set_num_threads(1)
m = Model.load(sys.argv[1] if len(sys.argv) > 1 else "models/table1-sim.safetensors")
net = SpecNet(m.spec, dropout=0.3, input_scale=10.0); net.load_engine(m); net.eval()
d, l, r = simulate(subject_seed=3, session_seed=3, reps=3, hold_s=20.0, rest_s=2.0)
w = windows_of(d, l.astype(np.int64), r == 2, 200, 200)
idx = np.random.default_rng(0).permutation(len(w))[:384]
x, y = w.batch(idx)
off = dict(rotation_sd=0.0, channel_gain_sd=0.0, global_gain_sd=0.0, noise_mv=0.0, mains_mv=0.0, p=1.0)
conds = {"none": {}, "rotation": dict(rotation_sd=0.12), "chan gain": dict(channel_gain_sd=0.1), "global gain": dict(global_gain_sd=0.1),
         "noise": dict(noise_mv=0.006), "mains": dict(mains_mv=0.03)}
with torch.no_grad():
    for k, c in conds.items():
        a = SessionAugment(**{**off, **c}); g = torch.Generator().manual_seed(0)
        logits = net(a(x, g))
        print(k, float((logits.argmax(1) == y).float().mean()), float(torch.nn.functional.cross_entropy(logits, y)))
print("rms mV", float(x.pow(2).mean().sqrt()))
