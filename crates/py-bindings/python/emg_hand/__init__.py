"""emg_hand: the Python front of the emg-hand control stack.

- ``Model``: the Rust Conv1D engine (load/save self-describing safetensors, ``predict`` on
  float32 windows [T, C] or batches [N, T, C], read in place, interpreter released).
- ``Voter`` and ``finger_table``: the paper's FIFO voter and Table VI look-up table.
- ``simulate``: labelled EMG from the built-in simulator, for training.
- ``read_session``: an MCAP session as NumPy arrays with labels.
- ``export``: weights from a PyTorch ``state_dict`` or Keras layer weights (NumPy only).
- ``train`` (needs the ``train`` extra, i.e. PyTorch): the Table I network and its training.
"""
from __future__ import annotations

import json
from typing import Any, Dict, Mapping, Optional

import numpy as np

from . import _emg_hand
from ._emg_hand import (
    EmgHandError,
    ModelError,
    RunError,
    SessionError,
    SimError,
    Voter,
    VoterError,
    finger_table,
    read_session,
    simulate,
)

__all__ = [
    "Model",
    "Voter",
    "finger_table",
    "simulate",
    "read_session",
    "table1_spec",
    "EmgHandError",
    "ModelError",
    "RunError",
    "SessionError",
    "SimError",
    "VoterError",
]


def table1_spec() -> Dict[str, Any]:
    """The paper's Table I architecture as a dict (the engine's JSON model description)."""
    return json.loads(_emg_hand.table1_spec_json())


class Model:
    """A model running in the Rust engine."""

    def __init__(self, native: "_emg_hand.Model") -> None:
        self._m = native

    @classmethod
    def load(cls, path: str, threads: int = 1, max_batch: int = 64, precision: str = "f32", kernel: str = "auto") -> "Model":
        """Loads a weights file written by ``save`` (or by the Rust side). ``precision`` is
        ``"f32"``, ``"bf16"`` (bf16 weights and activations, f32 sums; on AMX where the CPU has
        it, emulated otherwise) or ``"auto"`` (bf16 where AMX runs); ``kernel`` is ``"auto"``,
        ``"faer"``, ``"avx512"`` or ``"amx"`` (a kernel this CPU cannot run raises ValueError)."""
        return cls(_emg_hand.Model.load(str(path), threads, max_batch, precision, kernel))

    @classmethod
    def from_arrays(
        cls,
        spec: Mapping[str, Any] | str,
        arrays: Mapping[str, np.ndarray],
        layout: str = "canonical",
        threads: int = 1,
        max_batch: int = 64,
    ) -> "Model":
        """Builds a model from an architecture and ``layers.{i}.weight`` / ``layers.{i}.bias``
        arrays. ``layout`` is ``"canonical"`` (= ``"keras"``: conv [k, in, out], dense
        [in, out]) or ``"torch"`` (conv [out, in, k], dense [out, in], and the first dense layer
        after a flatten in PyTorch's channel-major flatten order; see ``export``)."""
        spec_json = spec if isinstance(spec, str) else json.dumps(spec)
        arrs = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in arrays.items()}
        return cls(_emg_hand.Model.from_arrays(spec_json, arrs, layout, threads, max_batch))

    def save(self, path: str, dtype: str = "f32", metadata: Optional[Mapping[str, str]] = None) -> None:
        """Writes a safetensors file (``dtype`` f32, f16 or bf16), architecture in its metadata."""
        self._m.save(str(path), dtype, dict(metadata or {}))

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Probabilities for one window [T, C] -> [classes] or a batch [N, T, C] -> [N, classes].
        C-contiguous float32 input is read in place; anything else is converted first."""
        return self._m.predict(np.ascontiguousarray(x, dtype=np.float32))

    @property
    def spec(self) -> Dict[str, Any]:
        return json.loads(self._m.spec_json)

    @property
    def input_shape(self) -> tuple:
        return self._m.input_shape

    @property
    def class_names(self) -> list:
        return self._m.class_names

    @property
    def sample_rate_hz(self) -> float:
        return self._m.sample_rate_hz

    @property
    def param_count(self) -> int:
        return self._m.param_count

    @property
    def metadata(self) -> Dict[str, str]:
        return self._m.metadata

    def tensor(self, name: str) -> np.ndarray:
        """A canonical tensor (conv [k, in, out], dense [in, out])."""
        return self._m.tensor(name)

    @property
    def native(self) -> "_emg_hand.Model":
        """The native object (``predict`` on it skips the Python-side conversion)."""
        return self._m

    def __repr__(self) -> str:
        return repr(self._m)
