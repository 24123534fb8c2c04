"""Weights from PyTorch or Keras into the engine's canonical layout, with NumPy only.

Canonical layout (row-major): conv1d weight [kernel, in, filters], dense weight [inputs, units],
biases [n]; names ``layers.{i}.weight`` / ``layers.{i}.bias`` with ``i`` the index in the
architecture's ``layers`` list. Flatten is channels-last (index ``t * C + c``).
"""
from __future__ import annotations

import json
from typing import Any, Dict, List, Mapping, Sequence, Tuple

import numpy as np

from ._emg_hand import ModelError, canonical_to_torch, torch_to_canonical  # noqa: F401  (re-exported)


def _conv_and_dense(spec: Mapping[str, Any]) -> List[Tuple[int, str]]:
    return [(i, l["type"]) for i, l in enumerate(spec["layers"]) if l["type"] in ("conv1d", "dense")]


def from_torch_state_dict(spec: Mapping[str, Any], state_dict: Mapping[str, Any], keys: Sequence[Tuple[str, str]] | None = None) -> Dict[str, np.ndarray]:
    """Canonical arrays from a PyTorch ``state_dict``.

    ``keys`` lists, in layer order, the (weight, bias) names of each Conv1d / Linear; by default
    the state dict's ``*.weight`` / ``*.bias`` entries are taken in order. Conv1d weights
    [out, in, k] become [k, in, out]; Linear weights [out, in] become [in, out]; and the first
    Linear after a flatten of a PyTorch [C, T] activation has its input columns reordered from
    ``c * T + t`` to the engine's ``t * C + c``.
    """
    def arr(v: Any) -> np.ndarray:
        if hasattr(v, "detach"):
            v = v.detach().cpu().float().numpy()
        return np.asarray(v, dtype=np.float32)

    layers = _conv_and_dense(spec)
    if keys is None:
        names = [k for k in state_dict if k.endswith(".weight")]
        keys = [(w, w[: -len("weight")] + "bias") for w in names]
    if len(keys) != len(layers):
        raise ModelError(f"state_dict has {len(keys)} weight tensors, the architecture has {len(layers)} conv1d/dense layers")
    spec_json = json.dumps(spec)
    out: Dict[str, np.ndarray] = {}
    for (i, kind), (wk, bk) in zip(layers, keys):
        w, b = arr(state_dict[wk]), arr(state_dict[bk])
        want = 3 if kind == "conv1d" else 2
        if w.ndim != want:
            what = "Conv1d weight must be [out, in, k]" if kind == "conv1d" else "Linear weight must be [out, in]"
            raise ModelError(f"{wk}: {what}, found shape {list(w.shape)}")
        # The layout mapping itself is the engine's (one implementation, also behind
        # Model.from_arrays(layout="torch") and SpecNet.load_engine).
        try:
            w = torch_to_canonical(spec_json, f"layers.{i}.weight", np.ascontiguousarray(w))
        except Exception as e:
            raise ModelError(f"{wk}: {e}") from e
        out[f"layers.{i}.weight"] = np.ascontiguousarray(w)
        out[f"layers.{i}.bias"] = np.ascontiguousarray(b)
    return out


def from_keras_weights(spec: Mapping[str, Any], layer_weights: Sequence[Sequence[np.ndarray]]) -> Dict[str, np.ndarray]:
    """Canonical arrays from Keras ``layer.get_weights()`` lists (kernel, bias) of each Conv1D /
    Dense layer in order. Keras's layouts ([k, in, out], [in, out]) and channels-last flatten are
    already canonical, so this only names and checks them; TensorFlow is not needed."""
    layers = _conv_and_dense(spec)
    if len(layer_weights) != len(layers):
        raise ModelError(f"{len(layer_weights)} Keras layers given, the architecture has {len(layers)} conv1d/dense layers")
    out: Dict[str, np.ndarray] = {}
    for (i, kind), wb in zip(layers, layer_weights):
        if len(wb) != 2:
            raise ModelError(f"layer {i}: expected [kernel, bias], found {len(wb)} arrays")
        k, b = (np.ascontiguousarray(a, dtype=np.float32) for a in wb)
        if (kind == "conv1d" and k.ndim != 3) or (kind == "dense" and k.ndim != 2):
            raise ModelError(f"layer {i}: {kind} kernel has shape {list(k.shape)}")
        out[f"layers.{i}.weight"] = k
        out[f"layers.{i}.bias"] = b
    return out
