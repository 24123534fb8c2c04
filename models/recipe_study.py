#!/usr/bin/env python3
"""A short side-by-side study of training recipes: each variant continues from the same starting
file for the same number of training windows, and is scored (Rust engine) on the same windows of
repetition 3 of the training session and of a new session of the training subjects. Prints a
markdown table (accuracy and CPU minutes per variant) and writes study.json.

    .venv/bin/python models/recipe_study.py --out-dir study --start models/table1-sim.safetensors \
        --epochs 3 --windows-per-epoch 4000

Not a benchmark of speed: CPU minutes are what each variant cost, on a machine doing nothing else.
"""
import argparse
import json
import os
import sys

VARIANTS = {
    "constant lr, one session (the shipped recipe)": ["--lr", "3e-4"],
    "+ augmentation": ["--lr", "3e-4", "--augment"],
    "+ augmentation, 5 sessions per subject": ["--lr", "3e-4", "--augment", "--sessions-per-subject", "5"],
    "+ augmentation, 5 sessions, cosine, label smoothing 0.1": ["--lr", "5e-4", "--augment", "--sessions-per-subject", "5",
                                                                "--schedule", "cosine", "--label-smoothing", "0.1"],
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out-dir", default="study")
    ap.add_argument("--start", default="models/table1-sim.safetensors")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--windows-per-epoch", type=int, default=4000)
    ap.add_argument("--subjects", type=int, nargs="+", default=list(range(1, 13)))
    ap.add_argument("--val-windows", type=int, default=1500)
    ap.add_argument("--only", nargs="*", help="run only the variants whose names contain one of these")
    args = ap.parse_args()
    from emg_hand.train import main as train

    results = {}
    for name, extra in VARIANTS.items():
        if args.only and not any(o in name for o in args.only):
            continue
        d = os.path.join(args.out_dir, str(len(results)))
        argv = ["--finetune", args.start, "--out", os.path.join(d, "m.safetensors"), "--out-dir", d, "--epochs", str(args.epochs),
                "--windows-per-epoch", str(args.windows_per_epoch), "--dropout", "0.3", "--val-windows", str(args.val_windows),
                "--train-subjects", *map(str, args.subjects), "--test-subjects", "101", "--hold-s", "20", "--eval-hop", "400", "--no-final-eval"] + extra
        print(f"== {name}: {' '.join(extra)}", file=sys.stderr, flush=True)
        assert train(argv) == 0
        h = json.load(open(os.path.join(d, "report.json")))["history"]
        results[name] = {"args": extra, "history": h}
        last = h[-1]
        print(json.dumps({name: {"val": last["val_accuracy"], "new_session": last["new_session_accuracy"], "cpu_minutes": last["cpu_minutes"]}}), flush=True)
    os.makedirs(args.out_dir, exist_ok=True)
    json.dump(results, open(os.path.join(args.out_dir, "study.json"), "w"), indent=1)
    print(f"| recipe ({args.epochs} x {args.windows_per_epoch} windows from {args.start}) | repetition 3 | new session | CPU min |")
    print("|---|---|---|---|")
    for name, r in results.items():
        last = r["history"][-1]
        print(f"| {name} | {100 * last['val_accuracy']:.1f} % | {100 * last['new_session_accuracy']:.1f} % | {last['cpu_minutes']:.1f} |")


if __name__ == "__main__":
    main()
