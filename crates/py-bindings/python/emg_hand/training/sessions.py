"""Recorded sessions as training windows: the check that a session is the spec's input, and
the train / validation splits of recorded sessions."""
from __future__ import annotations

import json
from typing import Any, Dict, Mapping, Optional, Sequence

import numpy as np

from .. import read_session
from .windows import Windows, concat, windows_of
from .._emg_hand import RunError, SessionError


def check_session_fits(path: str, s: Mapping[str, Any], spec: Mapping[str, Any]) -> None:
    """Refuses a session that is not the spec's input, naming the first difference and both
    sides: rate, channels, units, then the class names its labels index (a session that names
    none is taken on its shape), as the daemon's consumers refuse it."""
    rate, channels = float(s["sample_rate_hz"]), int(s["data"].shape[1])
    if rate != float(spec["sample_rate_hz"]):
        raise SessionError(f"{path}: the session has {rate:g} samples/s, the model spec {float(spec['sample_rate_hz']):g}")
    if channels != int(spec["input"]["channels"]):
        raise SessionError(f"{path}: the session has {channels} channels, the model spec {spec['input']['channels']}")
    meta = (s.get("metadata") or {}).get("session", {})
    units, want = meta.get("units", "mV"), spec.get("units", "mV")
    if units != want:
        raise SessionError(f"{path}: the session holds {units}, the model spec takes {want}")
    if "class_names" in meta:
        try:
            names = [str(n).strip() for n in json.loads(meta["class_names"])]
        except (ValueError, TypeError) as e:
            raise SessionError(f"{path}: metadata session.class_names is not a JSON list of names: {e}") from None
        model = [str(n).strip() for n in spec["class_names"]]
        for i, (a, b) in enumerate(zip(names, model)):
            if a != b:
                raise SessionError(f"{path}: class {i} is {a!r} in the session, {b!r} in the model spec: its labels would be trained as other gestures")
        if len(names) != len(model):
            raise SessionError(f"{path}: the session names {len(names)} classes ({', '.join(names)}), the model spec has {len(model)} ({', '.join(model)})")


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
        raise SessionError(f"{path}: no labelled frames in /emg/raw; fine-tuning needs the gesture the subject performed")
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
            raise RunError("--split session needs two sessions or more (the last one validates)")
        return {"train": concat(ws[:-1]), "val": ws[-1]}
    if how == "rep":
        train, val = [], []
        for p, w, r in zip(paths, ws, reps):
            known = np.unique(r[r >= 0])
            if len(known) < 2:
                raise SessionError(f"{p}: --split rep needs two repetitions or more (trial events), found {len(known)}")
            last = r == known[-1]
            train.append(w.subset(~last))
            val.append(w.subset(last))
        return {"train": concat(train), "val": concat(val)}
    raise RunError(f"--split: hold, tail, rep, session or none, found {how!r}")
