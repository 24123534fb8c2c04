#!/usr/bin/env python3
"""Does a per-person input calibration help the shipped file on people it has not seen? Scaling
input channel c by s_c is the same as scaling the first convolution's weights for that channel,
so a calibration of this kind stays inside Table I (the engine runs the scaled file as is).
s_c maps the person's per-channel RMS on a short recording (15 gestures x 2 holds of 2 s,
session seed 5, as in finetune_vs_classical.sh) to the training subjects' geometric mean RMS
(12 subjects, 15 gestures x 4 s): per channel, or one factor for all channels. Scored on a later
session (2 holds of 3 s, seed 9), windows every 100 samples, through the engine (f32), window
accuracy and voted (n = 5).

    .venv/bin/python models/gain_calibration.py [MODEL]
"""
import sys

import numpy as np
from safetensors.numpy import load_file

from emg_hand import Model, simulate
from emg_hand.training.scoring import evaluate
from emg_hand.training.windows import windows_of

#: Who is calibrated: held-out simulated people.
PEOPLE = [101, 102, 201, 202]


def rms(data, labels):
    held = labels >= 0
    return np.sqrt((data[held].astype(np.float64) ** 2).mean(0))


def calibration_study(path: str, people=PEOPLE):
    """Yields (person, {calibration: "window % (voted %)"}) for each person: the file as shipped,
    scaled per channel, and scaled by one factor."""
    spec = Model.load(path).spec
    arrays = {k: v.astype(np.float32) for k, v in load_file(path).items()}
    channels, t = spec["input"]["channels"], spec["input"]["time"]
    sim = dict(sample_rate_hz=float(spec["sample_rate_hz"]), channels=channels)
    pop = np.log([rms(d, l.astype(np.int64)) for d, l, _ in (simulate(subject_seed=s, session_seed=s, reps=1, hold_s=4.0, **sim) for s in range(1, 13))])
    target, target_all = np.exp(pop.mean(0)), np.exp(pop.mean())
    print("training subjects' RMS per channel (mV):", np.round(target, 4), "spread between subjects (log sd):", np.round(pop.std(0), 2))
    for person in people:
        d, l, _ = simulate(subject_seed=person, session_seed=5, reps=2, hold_s=2.0, **sim)
        g = rms(d, l.astype(np.int64))
        d2, l2, r2 = simulate(subject_seed=person, session_seed=9, reps=2, hold_s=3.0, **sim)
        later = windows_of(d2, l2.astype(np.int64), r2 >= 0, t, t // 2)
        row = {}
        for name, scale in [("as shipped", np.ones(channels)), ("per channel", target / g), ("one factor", np.full(channels, target_all / np.exp(np.log(g).mean())))]:
            a = dict(arrays)
            a["layers.0.weight"] = arrays["layers.0.weight"] * scale[None, :, None].astype(np.float32)  # [k, in, out]
            e = evaluate(Model.from_arrays(spec, a, threads=2), later)
            row[name] = f"{100 * e['accuracy']:.1f} ({100 * e['voted_accuracy']:.1f})"
        yield person, row


def main() -> None:
    path = sys.argv[1] if len(sys.argv) > 1 else "models/table1-sim.safetensors"
    for person, row in calibration_study(path):
        print(f"person {person}: {row}", flush=True)


if __name__ == "__main__":
    main()
