"""Training the Table I network in PyTorch on simulated (or recorded) EMG, and export to the
engine. Needs the ``train`` extra (PyTorch).

    emg-hand-train --out models/table1-sim.safetensors            # train on the simulator
    emg-hand-train --finetune models/table1-sim.safetensors --session me.mcap --out mine.safetensors
    emg-hand-train --session day1.mcap day2.mcap --split session --out mine.safetensors  # from scratch
    emg-hand-train --spec armband.json --session myo.mcap --split rep --out myo.safetensors
    emg-hand-train --device cuda --wall-minutes 8 --batch 512 --out gpu.safetensors        # on a GPU

Any architecture the engine runs trains: ``--spec FILE.json`` is an engine spec (the JSON of
``emg_hand.table1_spec()``: input time and channels, sample_rate_hz, class_names, layers); a
session must have the spec's rate and channels, and is refused naming both when it does not.
Sessions are split by gesture hold (``--split hold``: every third hold of each gesture
validates), inside every hold (``tail``: the last third of each hold validates), by repetition
(``rep``: each session's last repetition validates, as the paper's third) or by session
(``session``: the last session given validates).

Splits follow the paper: of each training subject's three repetitions, two train and the third
validates; held-out subjects test. The optimiser is Adam (lr 1e-4, betas 0.9/0.999, eps 1e-8 by
default). ``same`` padding is TensorFlow's (the engine's), done with an explicit ``F.pad``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict
from typing import Any, Dict, Optional, Sequence

import torch

from . import EmgHandError, Model, table1_spec
from .training.loop import TrainConfig, train, training_device
from .training.net import SpecNet, cpu_has_native_bf16, load_spec
from .training.scoring import baselines, evaluate
from .training.sessions import session_windows, split_sessions
from .training.windows import STARTING_INPUT_SCALE, DataConfig, concat, input_scale_of, simulated_splits


#: The splits scored at the end, in the report's order.
EVAL_SPLITS = ("val", "new_session", "test")


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="emg-hand-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="engine weights file to write (.safetensors)")
    ap.add_argument("--out-dir", default="train-out", help="checkpoints and report")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--windows-per-epoch", type=int, default=30000)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--input-scale", type=float, default=None, help="training-time input scale, folded into the first layer on export (default: 1 / the RMS of the training windows from scratch, 10 from a file or checkpoint)")
    ap.add_argument("--val-windows", type=int, default=1500)
    ap.add_argument("--beta1", type=float, default=0.9)
    ap.add_argument("--beta2", type=float, default=0.999)
    ap.add_argument("--eps", type=float, default=1e-8)
    ap.add_argument("--bf16", default="auto", choices=["auto", "on", "off"], help="bf16 autocast for training: auto = on where the device multiplies bf16 in hardware (a GPU that has it; a CPU with AMX or AVX512_BF16), float32 elsewhere (emulated bf16 is about 3x slower)")
    ap.add_argument("--no-bf16", action="store_true", help="the same as --bf16 off")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dropout", type=float, default=0.5, help="rate of the two dropout layers of Table I")
    ap.add_argument("--train-subjects", type=int, nargs="+", default=list(range(1, 7)))
    ap.add_argument("--test-subjects", type=int, nargs="+", default=[101, 102])
    ap.add_argument("--hold-s", type=float, default=20.0)
    ap.add_argument("--hop", type=int, default=20, help="training window hop in samples (20 = the paper's 10 ms)")
    ap.add_argument("--eval-hop", type=int, default=100, help="validation / test window hop in samples")
    ap.add_argument("--dtype", default="f16", choices=["f32", "f16", "bf16"], help="storage of the exported file")
    ap.add_argument("--finetune", help="start from this engine weights file")
    ap.add_argument("--from-checkpoint", help="start from a checkpoint.pt written by an earlier run (--epochs 0: only evaluate and export)")
    ap.add_argument("--session", nargs="+", help="fine-tune on these MCAP sessions (labels from /emg/raw)")
    ap.add_argument("--eval-session", nargs="+", help="with --session: also score these sessions (a later session of the same person: the report's new_session) before, after and every epoch of fine-tuning")
    ap.add_argument("--split", default="hold", choices=["hold", "tail", "rep", "session", "none"], help="with --session: validate on every third hold of each gesture, the last third of every hold, each session's last repetition, the last session, or nothing (train on every session; --eval-session scores later sittings)")
    ap.add_argument("--spec", help="engine spec (JSON, the layout of emg_hand.table1_spec()) to train instead of Table I; with --finetune the file's own spec is used")
    ap.add_argument("--sessions-per-subject", type=int, default=1, help="simulated sittings per training subject (the paper's, and more whose every repetition trains)")
    ap.add_argument("--session-hold-s", type=float, default=6.0, help="hold length of the extra sittings, s")
    ap.add_argument("--new-session-seed", type=int, default=1000, help="score a sitting no run trains on (session seed N + subject) of the training subjects; 0: off")
    ap.add_argument("--new-session-hold-s", type=float, default=5.0, help="hold length of that new sitting (2 repetitions), s")
    ap.add_argument("--schedule", default="constant", choices=["constant", "cosine"], help="lr schedule: constant, or warm-up then cosine to lr/100")
    ap.add_argument("--warmup", type=float, default=0.05, help="with --schedule cosine: fraction of the steps spent warming up")
    ap.add_argument("--label-smoothing", type=float, default=0.0)
    ap.add_argument("--ema", type=float, default=0.0, help="decay per step of a moving average of the weights, scored and exported instead of the trained weights (0: off; 0.99 averages over about 100 steps); --from-checkpoint resumes the average only with --ema, else the trained weights")
    ap.add_argument("--augment", action="store_true", help="session augmentation: armband rotation, contact gains, noise, mains (emg_hand.augment)")
    ap.add_argument("--augment-p", type=float, default=None, help="with --augment: the share of training windows augmented, the rest train as recorded (default 0.8)")
    ap.add_argument("--device", default="cpu", help="where the network trains: cpu, or cuda (a GPU; scoring and export stay on the engine, on the CPU)")
    ap.add_argument("--wall-minutes", type=float, default=0.0, help="wall-clock budget in minutes, as --cpu-minutes (for a GPU run, whose CPU time says little); with both, whichever ends first (0: none)")
    ap.add_argument("--cpu-minutes", type=float, default=0.0, help="CPU budget (minutes of this process): stop when it is spent, and run the lr schedule over it rather than over --epochs (0: none)")
    ap.add_argument("--no-final-eval", action="store_true", help="score only the per-epoch subsets (--val-windows), not every window of each split at the end")
    ap.add_argument("--eval-precision", default="f32", choices=["f32", "bf16", "int8", "auto"], help="engine precision that scores the exported file at the end (auto: what the daemon runs by default)")
    ap.add_argument("--freeze", type=int, default=0, help="keep the first N weight layers (convolutions, then dense) as loaded; only the rest train (with --finetune)")
    ap.add_argument("--baselines", action="store_true", help="also fit classical models (LDA on Hudgins TD, LDA / QDA on log-TD + covariance, per subject) on the training windows and score them on every split")
    args = ap.parse_args(argv)
    for name in ("sessions_per_subject", "epochs", "windows_per_epoch", "batch", "val_windows"):
        if getattr(args, name) < (1 if name != "epochs" else 0):
            ap.error(f"--{name.replace('_', '-')} must be at least {1 if name != 'epochs' else 0}, found {getattr(args, name)}")
    if not (args.lr > 0 and math.isfinite(args.lr)):
        ap.error(f"--lr must be a positive number, found {args.lr}")
    if not (args.ema == 0.0 or 0.0 < args.ema < 1.0):
        ap.error(f"--ema must be 0 (off) or in (0, 1), found {args.ema}")
    if not 0.0 <= args.label_smoothing < 1.0:
        ap.error(f"--label-smoothing must be in [0, 1), found {args.label_smoothing}")
    if not 0.0 <= args.warmup < 1.0:
        ap.error(f"--warmup must be in [0, 1), found {args.warmup}")
    if args.augment_p is not None and not args.augment:
        ap.error(f"--augment-p {args.augment_p} sets the share of augmented windows: it needs --augment")
    if args.augment_p is not None and not 0.0 <= args.augment_p <= 1.0:
        ap.error(f"--augment-p is a share of the training windows, in [0, 1], found {args.augment_p}")

    if args.no_bf16 and args.bf16 == "on":
        ap.error("--no-bf16 and --bf16 on contradict each other")
    try:
        device = training_device(args.device)
    except EmgHandError as e:
        ap.error(str(e))
    native = torch.cuda.is_bf16_supported() if device.type == "cuda" else cpu_has_native_bf16()
    bf16 = {"on": True, "off": False, "auto": native}[args.bf16] and not args.no_bf16
    print(json.dumps({"device": str(device), "autocast": "bf16" if bf16 else "float32", "native_bf16": native}), file=sys.stderr)
    for name in ("cpu_minutes", "wall_minutes"):
        if not (getattr(args, name) >= 0 and math.isfinite(getattr(args, name))):
            ap.error(f"--{name.replace('_', '-')} must be 0 (none) or a positive number of minutes, found {getattr(args, name)}")
    t_start = time.time()
    try:
        spec = Model.load(args.finetune).spec if args.finetune else (load_spec(args.spec) if args.spec else table1_spec())
    except (EmgHandError, OSError, RuntimeError) as e:
        ap.error(str(e))
    if args.input_scale is not None and not (math.isfinite(args.input_scale) and args.input_scale > 0):
        ap.error(f"--input-scale must be a positive number, found {args.input_scale}")
    net = SpecNet(spec, dropout=args.dropout, input_scale=args.input_scale or STARTING_INPUT_SCALE)
    if args.freeze and not args.finetune:
        ap.error(f"--freeze {args.freeze} keeps layers as loaded: it needs --finetune (a file to start from)")
    if args.freeze and args.from_checkpoint:
        ap.error("--freeze and --from-checkpoint: the checkpoint's Adam state covers every layer; resume without --freeze")
    if not 0 <= args.freeze < len(net.blocks):
        ap.error(f"--freeze: {args.finetune} has {len(net.blocks)} weight layers and the last must train, found {args.freeze}")
    if args.finetune:
        net.load_engine(Model.load(args.finetune))
    opt_state, first_epoch, ema_state = None, 0, None
    if args.from_checkpoint:
        ckpt = torch.load(args.from_checkpoint, map_location="cpu", weights_only=False)
        net.load_state_dict(ckpt["model"])
        opt_state, first_epoch = ckpt.get("optimizer"), int(ckpt.get("epoch") or 0)
        ema_state = ckpt.get("ema")
        print(json.dumps({"resumed_from": args.from_checkpoint, "epoch": ckpt.get("epoch")}), file=sys.stderr)
    cfg = TrainConfig(epochs=args.epochs, windows_per_epoch=args.windows_per_epoch, batch=args.batch, lr=args.lr,
                      beta1=args.beta1, beta2=args.beta2, eps=args.eps, bf16=bf16, threads=args.threads,
                      seed=args.seed, dropout=args.dropout, val_windows=args.val_windows, out_dir=args.out_dir,
                      schedule=args.schedule, warmup=args.warmup, label_smoothing=args.label_smoothing, augment=args.augment,
                      augment_p=TrainConfig.augment_p if args.augment_p is None else args.augment_p, cpu_minutes=args.cpu_minutes, wall_minutes=args.wall_minutes, device=args.device, freeze=args.freeze, ema=args.ema)
    if args.eval_session and not args.session:
        ap.error("--eval-session needs --session")
    if args.session:
        seen: Dict[str, str] = {}
        for p in list(args.session) + list(args.eval_session or []):
            key = os.path.realpath(p)
            if key in seen:
                ap.error(f"{p} is given twice ({seen[key]} and {p}): a session trained and evaluated on, or trained twice, would score the training windows as a later sitting's")
            seen[key] = p
    before: Dict[str, Any] = {}
    if args.session:
        T = spec["input"]["time"]
        try:
            splits = split_sessions(args.session, args.split, T, args.hop, spec)
            if args.eval_session:
                # A later sitting of the same person: what the simulated path calls a new
                # session, scored per epoch (the curve) as well as before and after.
                splits["new_session"] = concat([session_windows(p, T, args.eval_hop, spec) for p in args.eval_session])
        except EmgHandError as e:
            ap.error(str(e))
        data_cfg = {"sessions": args.session, "eval_sessions": args.eval_session or [], "split": args.split, "hop": args.hop, "eval_hop": args.eval_hop}
        if args.finetune or args.from_checkpoint:
            # What the run starts from; a from-scratch run has no "before" (its random weights
            # score chance, which says nothing).
            net.eval()
            start_engine = net.to_engine(threads=args.threads)
            before = {name: evaluate(start_engine, splits[name]) for name in EVAL_SPLITS if name in splits and len(splits[name])}
    else:
        dc = DataConfig(train_subjects=args.train_subjects, test_subjects=args.test_subjects, hold_s=args.hold_s, hop=args.hop, eval_hop=args.eval_hop,
                        window=spec["input"]["time"], sample_rate_hz=float(spec["sample_rate_hz"]), channels=spec["input"]["channels"],
                        sessions_per_subject=args.sessions_per_subject, session_hold_s=args.session_hold_s, new_session_seed=args.new_session_seed,
                        new_session_hold_s=args.new_session_hold_s)
        splits = simulated_splits(dc)
        data_cfg = asdict(dc)
    if args.input_scale is None and not (args.finetune or args.from_checkpoint):
        try:
            net.input_scale = input_scale_of(splits["train"])
        except EmgHandError as e:
            ap.error(str(e))
    print(json.dumps({"train_windows": len(splits["train"]), "val_windows": len(splits["val"]), "input_scale": net.input_scale}), file=sys.stderr)
    history = train(net, splits, cfg, opt_state=opt_state, first_epoch=first_epoch, ema_state=ema_state)
    net.eval()
    report: Dict[str, Any] = {"history": history, "data": data_cfg, "train": asdict(cfg), "input_scale": net.input_scale}
    meta = {"input_scale": str(net.input_scale), "trained_by": "emg_hand.train", "train_config": json.dumps(asdict(cfg)), "data": json.dumps(data_cfg)}
    # Written before it is scored, so nothing trained is lost if scoring fails; scored as the
    # daemon will run it: the exported file (its storage rounding included), loaded back.
    net.to_engine(threads=args.threads).save(args.out, args.dtype, meta)
    engine = Model.load(args.out, threads=args.threads, precision=args.eval_precision)
    report["eval_precision"] = args.eval_precision
    if before:
        report["before"] = before
    for name in EVAL_SPLITS if not args.no_final_eval else ():
        if name in splits and len(splits[name]):
            report[name] = evaluate(engine, splits[name])
    if args.baselines:
        report["baselines"] = baselines(splits, len(spec["class_names"]))
        print(json.dumps({"baselines": report["baselines"]}), file=sys.stderr)
    report["wall_seconds"] = time.time() - t_start
    with open(os.path.join(args.out_dir, "report.json"), "w") as f:
        json.dump(report, f, indent=1)
    summary = {k: (v["accuracy"], v["voted_accuracy"]) for k, v in report.items() if isinstance(v, dict) and "accuracy" in v}
    if before:
        summary["before"] = {k: (v["accuracy"], v["voted_accuracy"]) for k, v in before.items()}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
