#!/usr/bin/env python3
"""Writes models/README.md (the model card) from a training report.json, and the confusion
matrices as PNGs next to it (models/table1-sim.confusion-{val,test}.png).

    python3 models/make_card.py train-out/report.json > models/README.md
"""
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from confusion_png import write_png  # noqa: E402

NAMES = ["Thumb", "Index", "Middle", "Ring", "Little", "Thumb-Index", "Thumb-Middle", "Thumb-Ring", "Thumb-Little",
         "Hand Close", "Index-Middle", "Middle-Ring", "Ring-Little", "Index-Middle-Ring", "Middle-Ring-Little"]


SPLITS = {"val": "training subjects, repetition 3 of the training session", "new_session": "training subjects, a new session",
          "test": "held-out subjects"}


def write_curve(path, hist, offset):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [offset + h["cpu_minutes"] for h in hist]
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=100)
    averaged = any("trained_val_accuracy" in h for h in hist)
    for key, label, colour in (("val_accuracy", SPLITS["val"], "C0"), ("new_session_accuracy", SPLITS["new_session"], "C1")):
        y = [h.get(key) for h in hist]
        if any(v is not None for v in y):
            ax.plot(x, [100 * v if v is not None else float("nan") for v in y], marker=".", color=colour,
                    label=label + (" (weight average, exported)" if averaged else ""))
        # With --ema the trained weights are scored too; the first point is where both start.
        t = [h.get("trained_" + key, h.get(key) if h.get("loss") is None else None) for h in hist]
        if averaged and any(v is not None for v in t):
            ax.plot(x, [100 * v if v is not None else float("nan") for v in t], linestyle="--", color=colour, alpha=0.6,
                    label=label + " (trained weights)")
    ax.set_xlabel("CPU minutes of this run (2 cores: wall minutes are about half)")
    ax.set_ylabel("window accuracy, %")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main():
    r = json.load(open(sys.argv[1]))
    cmd = r.get("command", "see below")
    out = []
    out.append("# Model card: `table1-sim.safetensors`\n")
    out.append("The network of Jafarzadeh, Hussey & Tadesse (2019), Table I (16,650,255 parameters), trained on the "
               "emg-io simulator. Stored as float16 (computed in float32 by the engine). The daemon's `--sim` loads it by default.\n")
    out.append("## Reproduce\n")
    out.append(f"```sh\n{cmd}\n```\n")
    t = r["train"]
    d = r["data"]
    out.append("## Data and training\n")
    out.append(f"- Training subjects (simulator subject seeds): {d.get('train_subjects')}; held-out test subjects: {d.get('test_subjects')}.")
    out.append(f"- Paper schedule per subject: 15 gestures x 3 repetitions x {d.get('hold_s')} s; repetitions 1-2 train, repetition 3 validates; "
               f"held-out subjects test (all repetitions). Windows 200 x 8, training hop {d.get('hop')} samples, evaluation hop {d.get('eval_hop')}.")
    out.append(f"- Adam lr {t['lr']}, betas ({t['beta1']}, {t['beta2']}), eps {t['eps']}; batch {t['batch']}; dropout {t['dropout']}; "
               f"bf16 autocast on CPU: {t['bf16']}; seed {t['seed']}.")
    epochs = r.get("history", [])
    seen = sum(1 for _ in epochs)
    out.append(f"- Epochs of {t['windows_per_epoch']} random training windows: {r.get('epochs_done', seen)}; wall time {r.get('wall_minutes_total', r.get('wall_seconds', 0) / 60):.0f} min on 2 CPU cores (no GPU was available to this task).")
    for ph in r.get("phases", []):
        out.append(f"  - epochs {ph['epochs']}: subjects {ph['train_subjects']}, lr {ph['lr']}" + (f", {ph['wall_min']} min" if "wall_min" in ph else ""))
    out.append("")
    out.append("## Results (window accuracy, Rust engine on the exported file)\n")
    out.append("| split | windows | before the voter | after the voter (n = 5) | constant-gesture segments constant after the FIFO fills |")
    out.append("|---|---|---|---|---|")
    for k in SPLITS:
        if k in r:
            e = r[k]
            out.append(f"| {SPLITS[k]} | {e['windows']} | {100 * e['accuracy']:.1f} % | {100 * e['voted_accuracy']:.1f} % | {e['segments_constant_after_fill']} / {e['segments']} |")
    out.append("")
    if "baselines" in r:
        b = r["baselines"]
        cols = [k for k in SPLITS if k in r]
        out.append("### Beside classical models on the same windows\n")
        out.append("Fitted by `emg_hand.train --baselines` on 30,000 of the CNN's training windows (`emg_hand.classical`), window accuracy, no voter:\n")
        out.append("| model | " + " | ".join(SPLITS[k] for k in cols) + " |")
        out.append("|---" * (len(cols) + 1) + "|")
        out.append("| Table I (this file) | " + " | ".join(f"{100 * r[k]['accuracy']:.1f} %" for k in cols) + " |")
        for name, scores in b.items():
            out.append(f"| {name} | " + " | ".join(f"{100 * scores[k]:.1f} %" if k in scores else "-" for k in cols) + " |")
        out.append("")
    hist = [h for h in r.get("history", []) if h.get("cpu_minutes") is not None]
    if hist:
        here = os.path.dirname(os.path.abspath(__file__))
        try:
            write_curve(os.path.join(here, "table1-sim.curve.png"), hist, r.get("cpu_minutes_before", 0.0))
            out.append("### Accuracy against CPU time\n")
            out.append("Per epoch, through the engine, on fixed subsets of the splits (`history` in the report):\n")
            out.append("![accuracy against CPU minutes](table1-sim.curve.png)\n")
        except ImportError:
            pass
    if "extra_results" in r:
        out.append(r["extra_results"] + "\n")
    here = os.path.dirname(os.path.abspath(__file__))
    pngs = []
    for k in ("val", "test"):
        if k in r:
            name = f"table1-sim.confusion-{k}.png"
            write_png(os.path.join(here, name), r[k]["confusion"])
            pngs.append(f"![{'within subjects' if k == 'val' else 'held-out subjects'}]({name})")
    if pngs:
        out.append("## Confusion matrices (row-normalised; rows = true class, columns = predicted)\n")
        out.append("Within subjects (left) and held-out subjects (right):\n")
        out.append(" ".join(pngs) + "\n")
    if "val" in r:
        out.append("## Confusion matrix (within subjects; rows = true, columns = predicted)\n")
        conf = r["val"]["confusion"]
        out.append("| true \\ pred | " + " | ".join(str(i) for i in range(15)) + " |")
        out.append("|---" * 16 + "|")
        for i, row in enumerate(conf):
            out.append(f"| {i} {NAMES[i]} | " + " | ".join(str(v) for v in row) + " |")
        out.append("")
    if "notes" in r:
        out.append("## Notes\n")
        out.append(r["notes"] + "\n")
    print("\n".join(out))


if __name__ == "__main__":
    main()
