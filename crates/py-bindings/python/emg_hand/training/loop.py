"""The training loop: its configuration, the lr schedule, the weight average and the CPU
budget."""
from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..augment import SessionAugment
from .net import SpecNet
from .scoring import evaluate
from .windows import Windows
from .._emg_hand import ModelError, RunError


@dataclass
class TrainConfig:
    epochs: int = 10
    windows_per_epoch: int = 30000
    batch: int = 128
    lr: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8
    bf16: bool = True
    threads: int = 2
    seed: int = 0
    dropout: float = 0.5
    val_windows: int = 1500
    out_dir: str = "train-out"
    #: "constant" (lr throughout) or "cosine": a linear warm-up over `warmup` of the steps from
    #: lr / 10, then a cosine down to lr / 100 at the last step of the run.
    schedule: str = "constant"
    warmup: float = 0.05
    label_smoothing: float = 0.0
    #: Session augmentation (emg_hand.augment.SessionAugment) on the training windows.
    augment: bool = False
    #: With `augment`: the share of training windows that are augmented (the rest train as
    #: recorded; emg_hand.augment.SessionAugment.p).
    augment_p: float = 0.8
    #: A CPU budget in minutes of this process (0: none): the run stops when it is spent, and the
    #: cosine schedule runs over the budget instead of over the steps.
    cpu_minutes: float = 0.0
    #: The same in minutes of wall-clock time (0: none), for an accelerator, where the process's
    #: CPU time says little about the work done; with both, whichever is spent first.
    wall_minutes: float = 0.0
    #: Where the network trains: "cpu" or a PyTorch accelerator ("cuda", "cuda:1"); scoring and
    #: export always run through the engine on the CPU.
    device: str = "cpu"
    #: Weight layers (convolutions and dense, in order) kept as loaded: their weights and biases
    #: take no step, and no gradient is computed below the first trained layer, so a fine-tune
    #: that freezes the first convolutions skips their backward pass (Table I, freeze 2: conv1
    #: and conv2, 76 % of the forward FLOPs; an epoch 1.8x cheaper on 2 cores).
    freeze: int = 0
    #: Decay per step of an exponential moving average of the weights (0: off). With it on, the
    #: average is what is scored each epoch and what the run exports: it starts at the weights
    #: the run starts from and follows the trained weights with a horizon of 1 / (1 - ema) steps,
    #: so the noise of a high lr is averaged out instead of exported (a continued run's first
    #: epochs at a peak lr score below the file it started from; the average does not drop).
    ema: float = 0.0


class WeightAverage:
    """The exponential moving average of a network's trainable weights, kept beside it.
    ``swapped_in`` puts the average into the network for a while (scoring, export) and puts the
    trained weights back after; ``state`` / ``load`` carry it through a checkpoint."""

    def __init__(self, net: nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise RunError(f"ema: the decay per step must be in (0, 1), found {decay}")
        self.decay = decay
        # Views of the trainable weights (the optimiser steps them in place).
        self.params = [q.detach() for q in net.parameters() if q.requires_grad]
        self.avg = [q.clone() for q in self.params]

    @torch.no_grad()
    def update(self) -> None:
        torch._foreach_lerp_(self.avg, self.params, 1.0 - self.decay)

    def copy_into_net(self) -> None:
        torch._foreach_copy_(self.params, self.avg)

    @contextlib.contextmanager
    def swapped_in(self):
        trained = [q.clone() for q in self.params]
        self.copy_into_net()
        try:
            yield
        finally:
            torch._foreach_copy_(self.params, trained)

    def state(self) -> List[torch.Tensor]:
        return [a.clone() for a in self.avg]

    def load(self, avg: Sequence[torch.Tensor]) -> None:
        if len(avg) != len(self.avg) or any(a.shape != b.shape for a, b in zip(avg, self.avg)):
            raise ModelError("ema: the checkpoint's weight average does not match this network's trainable weights")
        for a, b in zip(self.avg, avg):
            a.copy_(b)


def lr_at(cfg: TrainConfig, progress: float) -> float:
    """The lr at `progress` in [0, 1] of the run: the fraction of the steps done, or, with a CPU
    budget, the fraction of the budget spent (so a run on a shared machine still ends its
    schedule when its budget ends)."""
    if cfg.schedule == "constant":
        return cfg.lr
    if cfg.schedule != "cosine":
        raise RunError(f"schedule must be constant or cosine, found {cfg.schedule!r}")
    p = min(max(progress, 0.0), 1.0)
    if p < cfg.warmup:
        return cfg.lr * (0.1 + 0.9 * p / cfg.warmup)
    q = (p - cfg.warmup) / max(1e-12, 1.0 - cfg.warmup)
    return cfg.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * q)))


def _progress(it, total: int, desc: str):
    try:
        from tqdm import tqdm  # type: ignore

        return tqdm(it, total=total, desc=desc, file=sys.stderr, leave=False)
    except ImportError:
        def gen():
            t0 = time.time()
            for i, x in enumerate(it):
                if i % max(1, total // 20) == 0:
                    print(f"\r{desc} {i}/{total} ({time.time() - t0:.0f}s)", end="", file=sys.stderr, flush=True)
                yield x
            print(file=sys.stderr)

        return gen()


def training_threads(asked: int) -> int:
    """PyTorch's threads for `asked`: at most the cores this process may run on (more only
    contend for them), and one inter-op thread (the network is one chain of layers); said on
    stderr when fewer than asked."""
    if asked < 1:
        raise RunError(f"threads: at least 1, found {asked}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    use = min(asked, cores)
    if use < asked:
        print(json.dumps({"threads": use, "asked": asked, "why": f"this process may run on {cores} core(s)"}), file=sys.stderr)
    with contextlib.suppress(RuntimeError):  # set once per process, before any parallel work
        torch.set_num_interop_threads(1)
    return use


def training_device(name: str) -> torch.device:
    """The PyTorch device `name`, refused naming it when this PyTorch cannot train there."""
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise RunError(f"device: {name!r} is not a PyTorch device ({e})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RunError(f"device: {name!r}, but this PyTorch ({torch.__version__}) sees no CUDA device")
    if device.type not in ("cpu", "cuda"):
        raise RunError(f"device: {name!r}: training runs on cpu or cuda")
    return device


def budget_spent(cfg: TrainConfig, cpu0: float, wall0: float) -> Optional[float]:
    """The share of the run's budget (CPU, wall or both) spent, or None without a budget."""
    shares = []
    if cfg.cpu_minutes:
        shares.append((time.process_time() - cpu0) / 60 / cfg.cpu_minutes)
    if cfg.wall_minutes:
        shares.append((time.monotonic() - wall0) / 60 / cfg.wall_minutes)
    return max(shares) if shares else None


def budget_name(cfg: TrainConfig) -> str:
    parts = [f"CPU budget of {cfg.cpu_minutes} min"] if cfg.cpu_minutes else []
    parts += [f"wall-clock budget of {cfg.wall_minutes} min"] if cfg.wall_minutes else []
    return " / ".join(parts)


def train(net: SpecNet, splits: Mapping[str, Windows], cfg: TrainConfig, log=print,
          opt_state: Optional[Mapping[str, Any]] = None, first_epoch: int = 0,
          ema_state: Optional[Sequence[torch.Tensor]] = None) -> List[Dict[str, Any]]:
    """Train `net` in place; `opt_state` resumes Adam's moments (the lr, betas and eps of `cfg` win).
    Each epoch's record carries the process's CPU seconds so far, and the accuracy (through the
    engine) on a fixed subset of each evaluation split: the accuracy-against-CPU-time curve.
    With ``cfg.ema`` the weight average is scored (the trained weights' scores beside it, as
    ``trained_*``) and left in `net` at the end; `ema_state` resumes it."""
    torch.manual_seed(cfg.seed + first_epoch)
    torch.set_num_threads(training_threads(cfg.threads))
    device = training_device(cfg.device)
    net.to(device)
    rng = np.random.default_rng(cfg.seed + first_epoch)
    gen = torch.Generator().manual_seed(cfg.seed + first_epoch)
    if not 0.0 <= cfg.augment_p <= 1.0:
        raise RunError(f"augment_p: a share of windows, in [0, 1], found {cfg.augment_p}")
    aug = SessionAugment(sample_rate_hz=float(net.spec.get("sample_rate_hz", 2000.0)), p=cfg.augment_p) if cfg.augment else None
    if not 0 <= cfg.freeze < len(net.blocks):
        raise RunError(f"freeze: the network has {len(net.blocks)} weight layers and the last must train, found {cfg.freeze}")
    for i, b in enumerate(net.blocks):
        b.requires_grad_(i >= cfg.freeze)
    opt = torch.optim.Adam([q for q in net.parameters() if q.requires_grad], lr=cfg.lr, betas=(cfg.beta1, cfg.beta2), eps=cfg.eps)
    if opt_state is not None:
        opt.load_state_dict(opt_state)
        for g in opt.param_groups:
            g.update(lr=cfg.lr, betas=(cfg.beta1, cfg.beta2), eps=cfg.eps)
    avg = WeightAverage(net, cfg.ema) if cfg.ema else None
    if avg is not None and ema_state is not None:
        avg.load(ema_state)
    os.makedirs(cfg.out_dir, exist_ok=True)
    history = []
    tr = splits["train"]
    n = min(cfg.windows_per_epoch, len(tr))
    steps_per_epoch = len(range(0, n, cfg.batch))
    total_steps = steps_per_epoch * cfg.epochs
    step = 0
    cpu0, wall0 = time.process_time(), time.monotonic()
    # Fixed subsets of the evaluation splits, the same every epoch.
    monitor = {}
    for name in ("val", "new_session"):
        if name in splits and len(splits[name]):
            v = splits[name]
            monitor[name] = v.subset(np.sort(np.random.default_rng(1).permutation(len(v))[: cfg.val_windows]))
    def score_monitor() -> Dict[str, float]:
        if not monitor:
            return {}
        engine = net.to_engine(threads=cfg.threads)
        return {name: evaluate(engine, sub)["accuracy"] for name, sub in monitor.items()}

    def score_shipped() -> Tuple[Dict[str, float], Dict[str, float]]:
        # What the run would export now (the average, with one on), and the trained weights.
        trained = score_monitor()
        if avg is None:
            return trained, {}
        with avg.swapped_in():
            return score_monitor(), trained

    if monitor and cfg.epochs:
        # Where the run starts from (the curve's first point).
        net.eval()
        scores = score_monitor()
        rec0 = {"epoch": first_epoch, "loss": None, "train_accuracy": None, "val_accuracy": scores.get("val"), "new_session_accuracy": scores.get("new_session"), "cpu_minutes": 0.0}
        history.append(rec0)
        log(json.dumps(rec0), flush=True)
        cpu0, wall0 = time.process_time(), time.monotonic()
    out_of_budget = False
    for epoch in range(cfg.epochs):
        net.train()
        order = rng.permutation(len(tr))[:n]
        t0 = time.time()
        total_loss, correct, seen = 0.0, 0, 0
        steps = range(0, n, cfg.batch)
        for i in _progress(steps, len(steps), f"epoch {epoch + 1}/{cfg.epochs}"):
            spent = budget_spent(cfg, cpu0, wall0)
            if spent is not None and spent >= 1.0:
                out_of_budget = True
                break
            x, y = tr.batch(order[i : i + cfg.batch])
            if aug is not None:
                x = aug(x, gen)
            x, y = x.to(device, non_blocking=True), y.to(device, non_blocking=True)
            progress = spent if spent is not None else step / max(1, total_steps)
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, progress)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
                logits = net(x)
            loss = F.cross_entropy(logits.float(), y, label_smoothing=cfg.label_smoothing)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if avg is not None:
                avg.update()
            step += 1
            total_loss += float(loss.detach()) * len(y)
            correct += int((logits.argmax(1) == y).sum())
            seen += len(y)
        if seen == 0:
            # The budget ran out before this epoch's first step: nothing was trained, so there is
            # no epoch to score, record or checkpoint (a record of 0 windows at accuracy 0 would
            # read as a collapse, and a checkpoint would claim an epoch that never ran).
            log(json.dumps({"stopped": f"{budget_name(cfg)} spent before epoch {first_epoch + epoch + 1}"}), flush=True)
            break
        net.eval()
        scores, trained = score_shipped()
        rec = {
            "epoch": first_epoch + epoch + 1,
            "loss": total_loss / max(1, seen),
            "train_accuracy": correct / max(1, seen),
            "windows": seen,
            "val_accuracy": scores.get("val"),
            "new_session_accuracy": scores.get("new_session"),
            "lr": opt.param_groups[0]["lr"],
            "seconds": time.time() - t0,
            "cpu_minutes": (time.process_time() - cpu0) / 60,
            "wall_minutes": (time.monotonic() - wall0) / 60,
        }
        rec.update({f"trained_{k}_accuracy": v for k, v in trained.items()})
        history.append(rec)
        log(json.dumps(rec), flush=True)
        ckpt = {"model": net.state_dict(), "optimizer": opt.state_dict(), "epoch": first_epoch + epoch + 1, "spec": net.spec}
        if avg is not None:
            ckpt["ema"] = avg.state()
        torch.save(ckpt, os.path.join(cfg.out_dir, "checkpoint.pt"))
        if out_of_budget:
            log(json.dumps({"stopped": f"{budget_name(cfg)} spent in epoch {rec['epoch']}"}), flush=True)
            break
    if avg is not None:
        avg.copy_into_net()
    net.to("cpu")
    return history
