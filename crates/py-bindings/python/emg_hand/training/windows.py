"""Windows as start indices into a recording, and the simulated training data the paper's
splits are drawn from."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from .. import simulate
from .._emg_hand import RunError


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


#: The input scale of a run that starts from a file or a checkpoint (the shipped model's).
STARTING_INPUT_SCALE = 10.0


def input_scale_of(w: Windows, most: int = 4000, seed: int = 0) -> float:
    """1 / the RMS of the samples of (up to `most`) training windows, to three significant
    digits: the network then sees inputs of unit size whatever the units' scale (mV, counts)."""
    if len(w) == 0:
        raise RunError("no training windows to choose an input scale from (give --input-scale)")
    idx = np.random.default_rng(seed).choice(len(w), size=min(most, len(w)), replace=False)
    rows = w.starts[idx][:, None] + np.arange(w.window)[None, :]
    rms = float(np.sqrt(np.mean(np.square(w.data[rows], dtype=np.float64))))
    if not (math.isfinite(rms) and rms > 0):
        raise RunError(f"the training windows' RMS is {rms}: no input scale follows from it (give --input-scale)")
    return float(f"{1.0 / rms:.3g}")
