"""Classical EMG classifiers, computed by the project on the same windows as the CNN, so the model
card can say what 1990s features reach on the data a user lives with.

- ``hudgins_td``: Hudgins' time-domain features per channel (mean absolute value, waveform length,
  zero crossings, slope sign changes), the usual baseline of the field.
- ``log_td_cov``: log MAV and log WL, ZC and SSC as rates, log variance per channel and the
  channels' correlation (upper triangle): the spatial pattern that tells neighbouring fingers apart.
- ``Lda`` (one covariance shared by every class) and ``Qda`` (one per class), both with shrinkage
  towards the diagonal so a short recording does not make a covariance singular.

Everything is numpy; a window is ``[T, C]`` in mV, as the engine takes it.
"""
from __future__ import annotations

from typing import Callable, Dict, Optional

import numpy as np

from ._emg_hand import RunError

#: Amplitude below which a zero crossing or slope change is noise, mV (the simulator's and a dry
#: electrode's baseline noise is a few microvolts RMS).
THRESHOLD_MV = 0.005


def _td(x: np.ndarray, thr: float):
    """x: [B, T, C] -> MAV, WL, ZC, SSC, each [B, C]."""
    mav = np.abs(x).mean(axis=1)
    d = np.diff(x, axis=1)
    wl = np.abs(d).sum(axis=1)
    a, b = x[:, :-1], x[:, 1:]
    zc = ((a * b < 0) & (np.abs(a - b) >= thr)).sum(axis=1)
    d1, d2 = d[:, :-1], d[:, 1:]
    ssc = ((d1 * d2 < 0) & ((np.abs(d1) >= thr) | (np.abs(d2) >= thr))).sum(axis=1)
    return mav, wl, zc.astype(np.float64), ssc.astype(np.float64)


def hudgins_td(x: np.ndarray, thr: float = THRESHOLD_MV) -> np.ndarray:
    """Hudgins TD features: [B, T, C] -> [B, 4 C]."""
    x = np.asarray(x, dtype=np.float64)
    return np.concatenate(_td(x, thr), axis=1)


def log_td_cov(x: np.ndarray, thr: float = THRESHOLD_MV) -> np.ndarray:
    """log TD + channel covariance: [B, T, C] -> [B, 5 C + C (C - 1) / 2]."""
    x = np.asarray(x, dtype=np.float64)
    t = x.shape[1]
    mav, wl, zc, ssc = _td(x, thr)
    xc = x - x.mean(axis=1, keepdims=True)
    cov = np.einsum("btc,btd->bcd", xc, xc) / t
    var = np.diagonal(cov, axis1=1, axis2=2)
    sd = np.sqrt(np.maximum(var, 1e-18))
    corr = cov / (sd[:, :, None] * sd[:, None, :])
    iu = np.triu_indices(x.shape[2], 1)
    eps = 1e-9
    return np.concatenate([np.log(mav + eps), np.log(wl + eps), zc / t, ssc / t, np.log(var + eps), corr[:, iu[0], iu[1]]], axis=1)


FEATURES: Dict[str, Callable[[np.ndarray], np.ndarray]] = {"hudgins_td": hudgins_td, "log_td_cov": log_td_cov}


class _Gaussian:
    def __init__(self, shrinkage: float = 0.05):
        if not 0.0 <= shrinkage <= 1.0:
            raise RunError(f"shrinkage must be in [0, 1], found {shrinkage}")
        self.shrinkage = shrinkage

    def _standardise(self, f: np.ndarray) -> np.ndarray:
        return (f - self.mu) / self.sd

    def _fit_scale(self, f: np.ndarray) -> np.ndarray:
        self.mu = f.mean(axis=0)
        self.sd = f.std(axis=0) + 1e-9
        return self._standardise(f)

    def _shrink(self, s: np.ndarray) -> np.ndarray:
        return (1 - self.shrinkage) * s + self.shrinkage * np.diag(np.diag(s)) + 1e-6 * np.eye(len(s))


class Lda(_Gaussian):
    """Linear discriminant analysis: class means, one shared covariance."""

    def fit(self, f: np.ndarray, y: np.ndarray, classes: int) -> "Lda":
        z = self._fit_scale(np.asarray(f, dtype=np.float64))
        self.classes = classes
        d = z.shape[1]
        self.means = np.zeros((classes, d))
        s = np.zeros((d, d))
        present = np.zeros(classes, dtype=bool)
        for k in range(classes):
            zk = z[y == k]
            if len(zk) == 0:
                continue
            present[k] = True
            self.means[k] = zk.mean(axis=0)
            s += (zk - self.means[k]).T @ (zk - self.means[k])
        s = self._shrink(s / max(len(z) - present.sum(), 1))
        inv = np.linalg.inv(s)
        self.w = self.means @ inv  # [K, d]
        self.b = -0.5 * np.einsum("kd,kd->k", self.w, self.means)
        self.b[~present] = -np.inf
        return self

    def scores(self, f: np.ndarray) -> np.ndarray:
        return self._standardise(np.asarray(f, dtype=np.float64)) @ self.w.T + self.b

    def predict(self, f: np.ndarray) -> np.ndarray:
        return self.scores(f).argmax(axis=1)

    def proba(self, f: np.ndarray) -> np.ndarray:
        return posteriors(self.scores(f))


class Qda(_Gaussian):
    """Quadratic discriminant analysis: one mean and covariance per class."""

    def fit(self, f: np.ndarray, y: np.ndarray, classes: int) -> "Qda":
        z = self._fit_scale(np.asarray(f, dtype=np.float64))
        self.classes = classes
        self.params = []
        for k in range(classes):
            zk = z[y == k]
            if len(zk) < 2:
                self.params.append(None)
                continue
            m = zk.mean(axis=0)
            s = self._shrink(np.cov(zk, rowvar=False))
            sign, logdet = np.linalg.slogdet(s)
            self.params.append((m, np.linalg.inv(s), logdet))
        return self

    def scores(self, f: np.ndarray) -> np.ndarray:
        z = self._standardise(np.asarray(f, dtype=np.float64))
        out = np.full((len(z), self.classes), -np.inf)
        for k, p in enumerate(self.params):
            if p is None:
                continue
            m, inv, logdet = p
            d = z - m
            out[:, k] = -0.5 * (np.einsum("nd,de,ne->n", d, inv, d) + logdet)
        return out

    def predict(self, f: np.ndarray) -> np.ndarray:
        return self.scores(f).argmax(axis=1)

    def proba(self, f: np.ndarray) -> np.ndarray:
        return posteriors(self.scores(f))


def posteriors(scores: np.ndarray) -> np.ndarray:
    """Class posteriors (equal priors) from discriminant scores: a softmax; -inf gives 0."""
    top = scores.max(axis=1, keepdims=True)
    e = np.exp(scores - top)
    return e / e.sum(axis=1, keepdims=True)


MODELS = {"lda": Lda, "qda": Qda}


def features_of(windows, kind: str, batch: int = 2048, pick: Optional[np.ndarray] = None) -> np.ndarray:
    """Features of ``emg_hand.training.windows.Windows`` (all of them, or the indices ``pick``)."""
    if kind not in FEATURES:
        raise RunError(f"unknown feature set {kind!r} (known: {', '.join(FEATURES)})")
    idx = np.arange(len(windows)) if pick is None else np.asarray(pick)
    out = []
    for i in range(0, len(idx), batch):
        x, _ = windows.batch(idx[i : i + batch])
        out.append(FEATURES[kind](x.numpy()))
    return np.concatenate(out) if out else np.zeros((0, 0))


def fit_classical(sessions, out, features: str = "log_td_cov", classifier: str = "lda", shrinkage: float = 0.05,
                  window_ms: float = 100.0, hop: int = 20, overwrite: bool = False):
    """``daemon fit`` from Python: a person's classical model fitted to labelled sessions and
    written to ``out``, the same windows (every ``hop`` frames, first and last frame of one
    gesture, no frame lost between) and the same fit, so the file predicts what the daemon's
    does. Class names come from each session's metadata (they must agree), else the look-up
    table's. Returns the ``ClassicalModel``."""
    import json
    import os

    from . import ClassicalModel, RunError, finger_table, read_session

    if os.path.exists(out) and not overwrite:
        raise RunError(f"{out}: the file exists (pass overwrite=True to replace it)")
    xs, ys, names, stream = [], [], None, None
    window = 0
    for p in sessions:
        s = read_session(str(p))
        meta = s["metadata"].get("session", {})
        these = json.loads(meta["class_names"]) if "class_names" in meta else [n for n, _ in finger_table()]
        fs, c = float(s["sample_rate_hz"]), s["data"].shape[1]
        if stream is None:
            stream, names = (c, fs, str(p)), these
            window = int(round(window_ms * fs / 1000.0))
        elif (c, fs) != stream[:2] or these != names:
            raise RunError(f"{p}: {c} channels at {fs} Hz with classes {these}; {stream[2]} has {stream[0]} at {stream[1]} Hz with {names}")
        labels, seq, data = s["labels"].astype(np.int64), s["seq"].astype(np.int64), s["data"]
        if (labels >= len(these)).any():
            raise RunError(f"{p}: a frame is labelled class {int(labels.max())}; the session names {len(these)} classes")
        starts = np.arange(0, len(labels) - window + 1, hop)
        ok = (labels[starts] >= 0) & (labels[starts] == labels[starts + window - 1]) & (seq[starts + window - 1] - seq[starts] == window - 1)
        starts = starts[ok]
        xs.append(np.stack([data[a : a + window] for a in starts]).astype(np.float32) if len(starts) else np.zeros((0, window, c), np.float32))
        ys.append(labels[starts])
    x, y = np.ascontiguousarray(np.concatenate(xs)), np.concatenate(ys)
    if len(y) == 0:
        raise RunError(f"no labelled windows of {window} frames in {', '.join(map(str, sessions))}")
    m = ClassicalModel.fit(x, y, names, stream[1], hop=hop, features=features, classifier=classifier, shrinkage=shrinkage,
                           sources=[str(p) for p in sessions])
    m.save(str(out))
    return m
