"""Training the Table I network in PyTorch on simulated (or recorded) EMG, and export to the
engine. Needs the ``train`` extra (PyTorch).

    emg-hand-train --out models/table1-sim.safetensors            # train on the simulator
    emg-hand-train --finetune models/table1-sim.safetensors --session me.mcap --out mine.safetensors
    emg-hand-train --session day1.mcap day2.mcap --split session --out mine.safetensors  # from scratch
    emg-hand-train --spec armband.json --session myo.mcap --split rep --out myo.safetensors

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
import contextlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from . import Model, Voter, classical, read_session, simulate, table1_spec
from .augment import SessionAugment
from .export import canonical_to_torch, from_torch_state_dict


def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bf16 in hardware (AMX tiles or AVX512_BF16), where PyTorch's
    bf16 autocast is the faster way to train. Without it oneDNN emulates bf16 and a Table I step
    takes about 3x as long as in float32 (measured on an AVX-512F Xeon without either: 15 against
    42 windows/s on 2 cores). Asked of PyTorch's CPU probe; False where this PyTorch has none."""
    probe = getattr(torch, "cpu", None)
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        f = getattr(probe, name, None)
        try:
            if f is not None and f():
                return True
        except RuntimeError:
            pass
    return False


def same_pads(n: int, k: int, s: int) -> Tuple[int, int, int]:
    out = math.ceil(n / s)
    total = max((out - 1) * s + k - n, 0)
    return out, total // 2, total - total // 2


class SpecNet(nn.Module):
    """A PyTorch network for an engine architecture (conv1d / flatten / dense / dropout /
    softmax). Input [N, T, C] like the engine; internally [N, C, T]; flatten is PyTorch's own
    (c * T + t), which ``export.from_torch_state_dict`` reorders for the engine. ``forward``
    returns logits (softmax is left to the loss)."""

    def __init__(self, spec: Mapping[str, Any], dropout: float = 0.5, input_scale: float = 1.0):
        super().__init__()
        self.spec = dict(spec)
        # Raw sEMG is a fraction of a mV: training sees x * input_scale, and the export folds the
        # scale into the first layer's weights, so the engine still takes raw mV.
        self.input_scale = float(input_scale)
        self.blocks = nn.ModuleList()
        self.plan: List[Tuple[str, Any]] = []
        t, c = spec["input"]["time"], spec["input"]["channels"]
        flat = None
        for layer in spec["layers"]:
            kind = layer["type"]
            if kind == "conv1d":
                k, s = layer["kernel"], layer["stride"]
                if layer["padding"] == "same":
                    out, left, right = same_pads(t, k, s)
                else:
                    out, left, right = (t - k) // s + 1, 0, 0
                self.blocks.append(nn.Conv1d(c, layer["filters"], k, stride=s))
                self.plan.append(("conv", (len(self.blocks) - 1, left, right, layer.get("activation") == "relu")))
                t, c = out, layer["filters"]
            elif kind == "flatten":
                flat = t * c
                self.plan.append(("flatten", None))
            elif kind == "dense":
                n_in = flat if flat is not None else c
                self.blocks.append(nn.Linear(n_in, layer["units"]))
                self.plan.append(("dense", (len(self.blocks) - 1, layer.get("activation") == "relu")))
                flat = layer["units"]
            elif kind == "dropout":
                self.plan.append(("dropout", nn.Dropout(dropout)))
            elif kind == "softmax":
                pass
        self.drops = nn.ModuleList([p[1] for p in self.plan if p[0] == "dropout"])
        # He initialisation keeps the activations' scale through the six ReLU convolutions
        # (PyTorch's default shrinks it about 6x in variance per layer, and training stalls).
        for b in self.blocks:
            nn.init.kaiming_normal_(b.weight, nonlinearity="relu")
            nn.init.zeros_(b.bias)
        # A small output layer starts the loss near ln(classes) instead of far above it.
        with torch.no_grad():
            self.blocks[-1].weight.mul_(0.1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.transpose(1, 2) * self.input_scale
        for kind, arg in self.plan:
            if kind == "conv":
                i, left, right, relu = arg
                x = self.blocks[i](F.pad(x, (left, right)))
                x = F.relu(x) if relu else x
            elif kind == "flatten":
                x = x.flatten(1)
            elif kind == "dense":
                i, relu = arg
                x = self.blocks[i](x)
                x = F.relu(x) if relu else x
            elif kind == "dropout":
                x = arg(x)
        return x

    def weight_keys(self) -> List[Tuple[str, str]]:
        return [(f"blocks.{i}.weight", f"blocks.{i}.bias") for i in range(len(self.blocks))]

    def to_engine(self, threads: int = 1, max_batch: int = 64) -> Model:
        sd = {k: v.detach().float().clone() for k, v in self.state_dict().items()}
        first = self.weight_keys()[0][0]
        sd[first] = sd[first] * self.input_scale
        arrays = from_torch_state_dict(self.spec, sd, self.weight_keys())
        return Model.from_arrays(self.spec, arrays, threads=threads, max_batch=max_batch)

    def load_engine(self, model: Model) -> None:
        """Copies an engine model's weights in (the inverse of ``to_engine``)."""
        names = [f"layers.{i}" for i, l in enumerate(self.spec["layers"]) if l["type"] in ("conv1d", "dense")]
        spec_json = json.dumps(self.spec)
        first_layer = True
        with torch.no_grad():
            for block, name in zip(self.blocks, names):
                # The engine's own mapping back to PyTorch's layout (export.canonical_to_torch).
                w = canonical_to_torch(spec_json, name + ".weight", model.tensor(name + ".weight"))
                if first_layer:
                    w = w / self.input_scale
                    first_layer = False
                block.weight.copy_(torch.from_numpy(np.ascontiguousarray(w, dtype=np.float32)))
                block.bias.copy_(torch.from_numpy(model.tensor(name + ".bias")))


# ---------------------------------------------------------------- data


@dataclass
class Windows:
    """Windows as start indices into a recording (nothing copied until a batch is built)."""
    data: np.ndarray  # [N, C] float32
    starts: np.ndarray  # int64
    labels: np.ndarray  # int64, one per window
    window: int
    #: Who each window comes from (the simulator's subject seed), where that is known.
    groups: Optional[np.ndarray] = None

    def batch(self, idx: np.ndarray) -> Tuple[torch.Tensor, torch.Tensor]:
        rows = self.starts[idx][:, None] + np.arange(self.window)[None, :]
        return torch.from_numpy(self.data[rows]), torch.from_numpy(self.labels[idx])

    def subset(self, idx: np.ndarray) -> "Windows":
        return Windows(self.data, self.starts[idx], self.labels[idx], self.window, None if self.groups is None else self.groups[idx])

    def __len__(self) -> int:
        return len(self.starts)


def windows_of(data: np.ndarray, labels: np.ndarray, keep: np.ndarray, window: int, hop: int, group: Optional[int] = None) -> Windows:
    """Windows of `window` frames every `hop` whose frames all carry the same gesture label and
    satisfy `keep`."""
    n = len(labels)
    starts = np.arange(0, n - window + 1, hop)
    first, last = labels[starts], labels[starts + window - 1]
    ok = (first >= 0) & (first == last) & keep[starts] & keep[starts + window - 1]
    starts = starts[ok]
    groups = None if group is None else np.full(len(starts), group, dtype=np.int64)
    return Windows(data=data, starts=starts.astype(np.int64), labels=labels[starts].astype(np.int64), window=window, groups=groups)


def concat(ws: Sequence[Windows]) -> Windows:
    offsets = np.cumsum([0] + [len(w.data) for w in ws[:-1]])
    grouped = all(w.groups is not None for w in ws)
    return Windows(
        data=np.concatenate([w.data for w in ws]),
        starts=np.concatenate([w.starts + o for w, o in zip(ws, offsets)]),
        labels=np.concatenate([w.labels for w in ws]),
        window=ws[0].window,
        groups=np.concatenate([w.groups for w in ws]) if grouped else None,
    )


@dataclass
class DataConfig:
    train_subjects: List[int] = field(default_factory=lambda: list(range(1, 7)))
    test_subjects: List[int] = field(default_factory=lambda: [101, 102])
    hold_s: float = 20.0
    rest_s: float = 2.0
    hop: int = 20
    eval_hop: int = 100
    window: int = 200
    sample_rate_hz: float = 2000.0
    channels: int = 8
    #: Sittings per training subject: the paper's session (session seed = subject seed; its
    #: repetitions 1-2 train, 3 validates) and `sessions_per_subject - 1` more, all of whose
    #: repetitions train (session seeds subject + 100000 k). What changes between sittings (the
    #: armband's small re-placement, contact gains, noise and mains pick-up) is what a person
    #: meets every time they put the electrodes on.
    sessions_per_subject: int = 1
    #: Hold length of the extra sittings, s (more sittings, not longer ones).
    session_hold_s: float = 6.0
    #: A sitting no training run uses (session seed `new_session_seed + subject`), of every
    #: training subject: the figure a user lives with. 0 turns it off.
    new_session_seed: int = 1000
    new_session_hold_s: float = 5.0
    new_session_reps: int = 2


def simulated_splits(cfg: DataConfig) -> Dict[str, Windows]:
    """train: reps 0-1 of the training subjects' paper session (and every rep of their extra
    sittings); val: rep 2 of the paper session; new_session: a sitting never trained on, of the
    same subjects; test: held-out subjects."""
    train, val, new, test = [], [], [], []
    sim = dict(rest_s=cfg.rest_s, sample_rate_hz=cfg.sample_rate_hz, channels=cfg.channels)
    for s in cfg.train_subjects:
        data, labels, reps = simulate(subject_seed=s, session_seed=s, reps=3, hold_s=cfg.hold_s, **sim)
        labels = labels.astype(np.int64)
        train.append(windows_of(data, labels, reps < 2, cfg.window, cfg.hop, s))
        val.append(windows_of(data, labels, reps == 2, cfg.window, cfg.eval_hop, s))
        for k in range(1, cfg.sessions_per_subject):
            data, labels, reps = simulate(subject_seed=s, session_seed=s + 100_000 * k, reps=3, hold_s=cfg.session_hold_s, **sim)
            train.append(windows_of(data, labels.astype(np.int64), reps >= 0, cfg.window, cfg.hop, s))
        if cfg.new_session_seed:
            data, labels, reps = simulate(subject_seed=s, session_seed=cfg.new_session_seed + s, reps=cfg.new_session_reps, hold_s=cfg.new_session_hold_s, **sim)
            new.append(windows_of(data, labels.astype(np.int64), reps >= 0, cfg.window, cfg.eval_hop, s))
    for s in cfg.test_subjects:
        data, labels, reps = simulate(subject_seed=s, session_seed=s, reps=3, hold_s=cfg.hold_s, **sim)
        test.append(windows_of(data, labels.astype(np.int64), reps >= 0, cfg.window, cfg.eval_hop, s))
    out = {"train": concat(train), "val": concat(val)}
    if new:
        out["new_session"] = concat(new)
    if test:
        out["test"] = concat(test)
    return out


# ---------------------------------------------------------------- evaluation


def evaluate(model: Model, w: Windows, fifo: int = 5, batch: int = 64) -> Dict[str, Any]:
    """Window accuracy before and after the voter (run over consecutive windows of each
    constant-gesture segment), and the confusion matrix, using the Rust engine."""
    k = len(model.class_names)
    preds = np.empty(len(w), dtype=np.int64)
    for i in range(0, len(w), batch):
        x, _ = w.batch(np.arange(i, min(i + batch, len(w))))
        preds[i : i + len(x)] = model.predict(x.numpy()).argmax(axis=1)
    conf = np.zeros((k, k), dtype=np.int64)
    np.add.at(conf, (w.labels, preds), 1)
    # Segments: runs of consecutive windows (one hop apart) with the same label.
    voted = np.empty_like(preds)
    if len(w) > 1:
        d = np.diff(w.starts)
        hop = d.min()
        cut = np.flatnonzero((np.diff(w.labels) != 0) | (d != hop)) + 1
    else:
        cut = np.array([], dtype=np.int64)
    bounds = [0] + cut.tolist() + [len(w)]
    constant_ok = 0
    for a, b in zip(bounds[:-1], bounds[1:]):
        v = Voter.vote_sequence(preds[a:b].tolist(), fifo, k)
        voted[a:b] = v
        constant_ok += int(all(c == w.labels[a] for c in v[fifo:]))
    return {
        "windows": int(len(w)),
        "accuracy": float((preds == w.labels).mean()),
        "voted_accuracy": float((voted == w.labels).mean()),
        "segments": len(bounds) - 1,
        "segments_constant_after_fill": constant_ok,
        "confusion": conf.tolist(),
    }


# ---------------------------------------------------------------- training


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
            raise ValueError(f"ema: the decay per step must be in (0, 1), found {decay}")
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
            raise ValueError("ema: the checkpoint's weight average does not match this network's trainable weights")
        for a, b in zip(self.avg, avg):
            a.copy_(b)


def lr_at(cfg: TrainConfig, progress: float) -> float:
    """The lr at `progress` in [0, 1] of the run: the fraction of the steps done, or, with a CPU
    budget, the fraction of the budget spent (so a run on a shared machine still ends its
    schedule when its budget ends)."""
    if cfg.schedule == "constant":
        return cfg.lr
    if cfg.schedule != "cosine":
        raise ValueError(f"schedule must be constant or cosine, found {cfg.schedule!r}")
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


#: The input scale of a run that starts from a file or a checkpoint (the shipped model's).
STARTING_INPUT_SCALE = 10.0


def input_scale_of(w: Windows, most: int = 4000, seed: int = 0) -> float:
    """1 / the RMS of the samples of (up to `most`) training windows, to three significant
    digits: the network then sees inputs of unit size whatever the units' scale (mV, counts)."""
    if len(w) == 0:
        raise ValueError("no training windows to choose an input scale from (give --input-scale)")
    idx = np.random.default_rng(seed).choice(len(w), size=min(most, len(w)), replace=False)
    rows = w.starts[idx][:, None] + np.arange(w.window)[None, :]
    rms = float(np.sqrt(np.mean(np.square(w.data[rows], dtype=np.float64))))
    if not (math.isfinite(rms) and rms > 0):
        raise ValueError(f"the training windows' RMS is {rms}: no input scale follows from it (give --input-scale)")
    return float(f"{1.0 / rms:.3g}")


def training_threads(asked: int) -> int:
    """PyTorch's threads for `asked`: at most the cores this process may run on (more only
    contend for them), and one inter-op thread (the network is one chain of layers); said on
    stderr when fewer than asked."""
    if asked < 1:
        raise ValueError(f"threads: at least 1, found {asked}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    use = min(asked, cores)
    if use < asked:
        print(json.dumps({"threads": use, "asked": asked, "why": f"this process may run on {cores} core(s)"}), file=sys.stderr)
    with contextlib.suppress(RuntimeError):  # set once per process, before any parallel work
        torch.set_num_interop_threads(1)
    return use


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
    rng = np.random.default_rng(cfg.seed + first_epoch)
    gen = torch.Generator().manual_seed(cfg.seed + first_epoch)
    if not 0.0 <= cfg.augment_p <= 1.0:
        raise ValueError(f"augment_p: a share of windows, in [0, 1], found {cfg.augment_p}")
    aug = SessionAugment(sample_rate_hz=float(net.spec.get("sample_rate_hz", 2000.0)), p=cfg.augment_p) if cfg.augment else None
    if not 0 <= cfg.freeze < len(net.blocks):
        raise ValueError(f"freeze: the network has {len(net.blocks)} weight layers and the last must train, found {cfg.freeze}")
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
    cpu0 = time.process_time()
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
        cpu0 = time.process_time()
    out_of_budget = False
    for epoch in range(cfg.epochs):
        net.train()
        order = rng.permutation(len(tr))[:n]
        t0 = time.time()
        total_loss, correct, seen = 0.0, 0, 0
        steps = range(0, n, cfg.batch)
        for i in _progress(steps, len(steps), f"epoch {epoch + 1}/{cfg.epochs}"):
            spent = (time.process_time() - cpu0) / 60
            if cfg.cpu_minutes and spent >= cfg.cpu_minutes:
                out_of_budget = True
                break
            x, y = tr.batch(order[i : i + cfg.batch])
            if aug is not None:
                x = aug(x, gen)
            progress = spent / cfg.cpu_minutes if cfg.cpu_minutes else step / max(1, total_steps)
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, progress)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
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
            log(json.dumps({"stopped": f"CPU budget of {cfg.cpu_minutes} min spent before epoch {first_epoch + epoch + 1}"}), flush=True)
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
        }
        rec.update({f"trained_{k}_accuracy": v for k, v in trained.items()})
        history.append(rec)
        log(json.dumps(rec), flush=True)
        ckpt = {"model": net.state_dict(), "optimizer": opt.state_dict(), "epoch": first_epoch + epoch + 1, "spec": net.spec}
        if avg is not None:
            ckpt["ema"] = avg.state()
        torch.save(ckpt, os.path.join(cfg.out_dir, "checkpoint.pt"))
        if out_of_budget:
            log(json.dumps({"stopped": f"CPU budget of {cfg.cpu_minutes} min spent in epoch {rec['epoch']}"}), flush=True)
            break
    if avg is not None:
        avg.copy_into_net()
    return history


def baselines(splits: Mapping[str, Windows], classes: int, fit_windows: int = 30000, seed: int = 0) -> Dict[str, Dict[str, float]]:
    """Classical models fitted on (a sample of) the training windows and scored on every other
    split: pooled LDA on Hudgins TD, pooled QDA and LDA on log TD + channel covariance, and, where
    windows carry their subject, one LDA per subject (log TD + covariance)."""
    tr = splits["train"]
    pick = np.sort(np.random.default_rng(seed).permutation(len(tr))[:fit_windows])
    sub = tr.subset(pick)
    out: Dict[str, Dict[str, float]] = {}
    feats = {k: classical.features_of(sub, k) for k in ("hudgins_td", "log_td_cov")}
    evals = {name: w for name, w in splits.items() if name != "train" and len(w)}
    eval_feats = {name: {k: classical.features_of(w, k) for k in feats} for name, w in evals.items()}
    # One person's recording (no subjects, or one): its models are that person's own.
    pooled = "pooled " if sub.groups is not None and len(np.unique(sub.groups)) > 1 else ""
    for label, kind, model in (("LDA, Hudgins TD", "hudgins_td", "lda"), ("LDA, log-TD + covariance", "log_td_cov", "lda"),
                               ("QDA, log-TD + covariance", "log_td_cov", "qda")):
        label = pooled + label
        m = classical.MODELS[model]().fit(feats[kind], sub.labels, classes)
        out[label] = {name: float((m.predict(eval_feats[name][kind]) == w.labels).mean()) for name, w in evals.items()}
    if pooled:
        per: Dict[str, List[Tuple[int, int]]] = {}
        for g in np.unique(sub.groups):
            m = classical.Lda().fit(feats["log_td_cov"][sub.groups == g], sub.labels[sub.groups == g], classes)
            for name, w in evals.items():
                if w.groups is None or not (w.groups == g).any():
                    continue
                sel = w.groups == g
                per.setdefault(name, []).append((int((m.predict(eval_feats[name]["log_td_cov"][sel]) == w.labels[sel]).sum()), int(sel.sum())))
        out["per-subject LDA, log-TD + covariance"] = {name: sum(a for a, _ in v) / sum(b for _, b in v) for name, v in per.items()}
    return out


def load_spec(path: str) -> Dict[str, Any]:
    """An engine spec from a JSON file; a missing or mistyped field is named with the file."""
    try:
        with open(path) as f:
            spec = json.load(f)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable JSON engine spec: {e}") from None
    need = {"input": dict, "sample_rate_hz": (int, float), "class_names": list, "layers": list}
    for key, typ in need.items():
        if not isinstance(spec.get(key), typ):
            raise ValueError(f"{path}: field `{key}` is missing or has the wrong type (see emg_hand.table1_spec())")
    for key in ("time", "channels"):
        if not isinstance(spec["input"].get(key), int) or spec["input"][key] < 1:
            raise ValueError(f"{path}: field `input.{key}` must be a positive integer, found {spec['input'].get(key)!r}")
    # The layers themselves (kinds, shapes) are checked by the engine when the model is built.
    return spec


def check_session_fits(path: str, s: Mapping[str, Any], spec: Mapping[str, Any]) -> None:
    """Refuses a session that is not the spec's input, naming the first difference and both
    sides: rate, channels, units, then the class names its labels index (a session that names
    none is taken on its shape), as the daemon's consumers refuse it."""
    rate, channels = float(s["sample_rate_hz"]), int(s["data"].shape[1])
    if rate != float(spec["sample_rate_hz"]):
        raise ValueError(f"{path}: the session has {rate:g} samples/s, the model spec {float(spec['sample_rate_hz']):g}")
    if channels != int(spec["input"]["channels"]):
        raise ValueError(f"{path}: the session has {channels} channels, the model spec {spec['input']['channels']}")
    meta = (s.get("metadata") or {}).get("session", {})
    units, want = meta.get("units", "mV"), spec.get("units", "mV")
    if units != want:
        raise ValueError(f"{path}: the session holds {units}, the model spec takes {want}")
    if "class_names" in meta:
        try:
            names = [str(n).strip() for n in json.loads(meta["class_names"])]
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path}: metadata session.class_names is not a JSON list of names: {e}") from None
        model = [str(n).strip() for n in spec["class_names"]]
        for i, (a, b) in enumerate(zip(names, model)):
            if a != b:
                raise ValueError(f"{path}: class {i} is {a!r} in the session, {b!r} in the model spec: its labels would be trained as other gestures")
        if len(names) != len(model):
            raise ValueError(f"{path}: the session names {len(names)} classes ({', '.join(names)}), the model spec has {len(model)} ({', '.join(model)})")


def session_windows(path: str, window: int, hop: int, spec: Optional[Mapping[str, Any]] = None, reps_out: Optional[list] = None) -> Windows:
    """Windows of one recorded session, labelled from its `/emg/raw` labels; windows that span a
    gesture change or an unlabelled frame are left out. A session without labels is refused,
    and so is one whose rate or channels differ from `spec`. With `reps_out`, the repetition of
    each window (from the session's trial events, -1 outside one) is appended to it."""
    s = read_session(path)
    if spec is not None:
        check_session_fits(path, s, spec)
    labels = s["labels"].astype(np.int64)
    if not (labels >= 0).any():
        raise ValueError(f"{path}: no labelled frames in /emg/raw; fine-tuning needs the gesture the subject performed")
    w = windows_of(s["data"], labels, np.ones(len(labels), bool), window, hop)
    # Frames lost in the recording (sequence gaps) would join two moments into one window.
    seq = s["seq"].astype(np.int64)
    ok = seq[w.starts + window - 1] - seq[w.starts] == window - 1
    if reps_out is not None:
        reps_out.append(np.asarray(s["reps"], dtype=np.int64)[w.starts[ok]])
    return Windows(w.data, w.starts[ok], w.labels[ok], window)


def segments(w: Windows) -> np.ndarray:
    """Segment index of every window: runs of consecutive windows (one hop apart) with one label."""
    if len(w) == 0:
        return np.zeros(0, dtype=np.int64)
    d = np.diff(w.starts)
    hop = d.min() if len(d) else 1
    new = np.concatenate([[True], (np.diff(w.labels) != 0) | (d != hop)])
    return np.cumsum(new) - 1


def session_splits(w: Windows) -> Dict[str, Windows]:
    """Fine-tuning split of recorded sessions by gesture hold: of each gesture's holds, every
    third (the 3rd, 6th, ...) validates and the others train, so that no validation window
    overlaps a training window. Gestures held fewer than three times only train."""
    seg = segments(w)
    val = np.zeros(len(w), dtype=bool)
    for c in np.unique(w.labels):
        segs = np.unique(seg[w.labels == c])
        for k, sid in enumerate(segs):
            if k % 3 == 2:
                val |= seg == sid
    return {"train": w.subset(~val), "val": w.subset(val)}


def tail_splits(w: Windows, fraction: float = 1 / 3) -> Dict[str, Windows]:
    """Split inside every hold: windows in the last `fraction` of each hold validate, windows that
    end before that part train, windows that straddle the cut are left out (nothing overlaps).
    For a recording with one hold per gesture and repetition whose repetitions differ too much
    to validate on one: it scores the session within itself, as the paper's per-person figure."""
    seg = segments(w)
    train = np.zeros(len(w), dtype=bool)
    val = np.zeros(len(w), dtype=bool)
    for sid in np.unique(seg):
        idx = np.flatnonzero(seg == sid)
        first, end = int(w.starts[idx[0]]), int(w.starts[idx[-1]]) + w.window
        cut = end - int(round(fraction * (end - first)))
        val[idx[w.starts[idx] >= cut]] = True
        train[idx[w.starts[idx] + w.window <= cut]] = True
    return {"train": w.subset(train), "val": w.subset(val)}


def split_sessions(paths: Sequence[str], how: str, window: int, hop: int, spec: Mapping[str, Any]) -> Dict[str, Windows]:
    """The train / val split of recorded sessions: by ``hold`` (see ``session_splits``), by
    ``rep`` (each session's last repetition validates) or by ``session`` (the last validates)."""
    reps: list = []
    ws = [session_windows(p, window, hop, spec, reps) for p in paths]
    if how == "none":
        w = concat(ws)
        return {"train": w, "val": w.subset(np.zeros(len(w), dtype=bool))}
    if how == "hold":
        return session_splits(concat(ws))
    if how == "tail":
        return tail_splits(concat(ws))
    if how == "session":
        if len(ws) < 2:
            raise ValueError("--split session needs two sessions or more (the last one validates)")
        return {"train": concat(ws[:-1]), "val": ws[-1]}
    if how == "rep":
        train, val = [], []
        for p, w, r in zip(paths, ws, reps):
            known = np.unique(r[r >= 0])
            if len(known) < 2:
                raise ValueError(f"{p}: --split rep needs two repetitions or more (trial events), found {len(known)}")
            last = r == known[-1]
            train.append(w.subset(~last))
            val.append(w.subset(last))
        return {"train": concat(train), "val": concat(val)}
    raise ValueError(f"--split: hold, tail, rep, session or none, found {how!r}")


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
    ap.add_argument("--bf16", default="auto", choices=["auto", "on", "off"], help="bf16 autocast for training: auto = on where the CPU multiplies bf16 in hardware (AMX or AVX512_BF16), float32 elsewhere (emulated bf16 is about 3x slower)")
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
    bf16 = {"on": True, "off": False, "auto": cpu_has_native_bf16()}[args.bf16] and not args.no_bf16
    print(json.dumps({"autocast": "bf16" if bf16 else "float32", "cpu_native_bf16": cpu_has_native_bf16()}), file=sys.stderr)
    t_start = time.time()
    try:
        spec = Model.load(args.finetune).spec if args.finetune else (load_spec(args.spec) if args.spec else table1_spec())
    except (ValueError, OSError, RuntimeError) as e:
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
                      augment_p=TrainConfig.augment_p if args.augment_p is None else args.augment_p, cpu_minutes=args.cpu_minutes, freeze=args.freeze, ema=args.ema)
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
        except ValueError as e:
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
        except ValueError as e:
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
