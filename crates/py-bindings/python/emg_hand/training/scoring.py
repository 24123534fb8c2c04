"""Scores of a model on windows: the engine's window and voted accuracy, and the classical
baselines fitted on the same training windows."""
from __future__ import annotations

from typing import Any, Dict, List, Mapping, Tuple

import numpy as np

from .. import Model, Voter, classical
from .windows import Windows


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
