"""emg_hand: the Python front of the emg-hand control stack.

- ``Model``: the Rust Conv1D engine (load/save self-describing safetensors, ``predict`` on
  float32 windows [T, C] or batches [N, T, C], read in place, interpreter released).
- ``Voter`` and ``finger_table``: the paper's FIFO voter and Table VI look-up table.
- ``simulate``: labelled EMG from the built-in simulator, for training.
- ``read_session``: an MCAP session as NumPy arrays with labels.
- ``write_session``: NumPy arrays (any dataset) -> an MCAP session in the daemon's layout, written
  by the Rust recorder, which training, ``daemon calibrate``, ``daemon replay`` and the daemon's
  file source read.
- ``export``: weights from a PyTorch ``state_dict`` or Keras layer weights (NumPy only).
- ``train`` (needs the ``train`` extra, i.e. PyTorch): the Table I network and its training.
"""
from __future__ import annotations

import json
import os
from typing import Any, Dict, Mapping, Optional, Sequence

import numpy as np

from . import _emg_hand
from ._emg_hand import (
    ClassicalModel,
    EmgHandError,
    ModelError,
    RunError,
    SessionError,
    SimError,
    Voter,
    VoterError,
    classical_features,
    finger_table,
    read_session,
    simulate,
)

__all__ = [
    "Model",
    "ClassicalModel",
    "classical_features",
    "fit_classical",
    "Voter",
    "finger_table",
    "simulate",
    "read_session",
    "write_session",
    "table1_spec",
    "EmgHandError",
    "ModelError",
    "RunError",
    "SessionError",
    "SimError",
    "VoterError",
]


def _per_frame(name: str, a: Any, frames: int) -> np.ndarray:
    """An integer array of one value per frame (-1 for none), or RunError naming ``name``."""
    arr = np.asarray(a)
    if arr.dtype == np.bool_ or arr.dtype.kind not in "iu":
        raise RunError(f"{name}: dtype {arr.dtype} is not an integer type (one integer per frame, -1 for none)")
    if arr.shape != (frames,):
        raise RunError(f"{name}: expected shape ({frames},), one value per frame of data, found {arr.shape}")
    if arr.dtype.kind == "u" and arr.size and int(arr.max()) > np.iinfo(np.int64).max:
        raise RunError(f"{name}: value {int(arr.max())} is out of range")
    return np.ascontiguousarray(arr, dtype=np.int64)


def write_session(
    path: "str | os.PathLike[str]",
    data: np.ndarray,
    labels: Optional[np.ndarray],
    sample_rate_hz: float,
    *,
    reps: Optional[np.ndarray] = None,
    class_names: Optional[Sequence[str]] = None,
    metadata: Optional[Mapping[str, str]] = None,
    chunk_frames: int = 20,
    compression: str = "zstd",
    source: Optional[str] = None,
    units: str = "mV",
    mv_per_count: Optional[float] = None,
) -> Dict[str, int]:
    """Writes EMG from any source as an MCAP session in the layout the daemon records.

    ``data`` is [frames, channels] in ``units``: ``"mV"`` (the default), ``"uV"``, ``"V"``, or
    ``"counts"`` with ``mv_per_count`` (the size of one ADC count in mV); the session holds mV
    and records what the data were in. Integer data are counts or microvolts, never mV or V (the
    rule ``daemon import-csv`` applies: whole millivolts are counts under the wrong name), and a
    count without its size is refused. float32 mV is written as is; ``labels`` is
    [frames] integers, the gesture class of each frame, -1 for none (``None``: all unlabelled);
    ``sample_rate_hz`` the rate; ``reps`` optionally [frames] repetition numbers (-1 for none),
    written as ``trial`` events that ``read_session`` returns as ``reps``; ``class_names``
    checks the labels against them and names the label events; ``metadata`` adds entries to the
    ``session`` metadata record. The file is written by the Rust recorder, in raw chunks of
    ``chunk_frames`` frames, so ``read_session``, ``daemon replay``, ``daemon calibrate``, the
    daemon's file source (``source.kind = "file"``) and the ``mcap`` package read it.

    Every argument is checked before the file is created; a bad one raises ``RunError`` naming
    it (shape, dtype, the first NaN / infinite sample by frame and channel, a label out of
    range). Returns the counts written: ``frames``, ``labelled``, ``trials``, ``chunks``.
    """
    arr = np.asarray(data)
    if not isinstance(units, str) or (mv_per_count is not None and (isinstance(mv_per_count, bool) or not isinstance(mv_per_count, (int, float, np.integer, np.floating)))):
        raise RunError(f"units: expected a unit name and, for counts, a number of mV per count, found {units!r}, {mv_per_count!r}")
    scale, takes_integers, integer_refusal = _emg_hand.input_units(units, None if mv_per_count is None else float(mv_per_count))
    if arr.dtype == np.bool_ or arr.dtype.kind not in "fiu":
        raise RunError(f"data: dtype {arr.dtype} is not a number type (floating point, or integer counts / microvolts)")
    if arr.dtype.kind in "iu" and not takes_integers:
        raise RunError(integer_refusal)
    if arr.ndim != 2:
        raise RunError(f"data: expected a 2-D array [frames, channels], found shape {arr.shape}")
    if scale != 1.0 or arr.dtype.kind in "iu":
        arr = arr.astype(np.float64) * scale
    if arr.dtype != np.float32 and arr.size:
        big = np.isfinite(arr) & (np.abs(arr) > np.finfo(np.float32).max)
        if big.any():
            f, c = (int(i) for i in np.argwhere(big)[0])
            raise RunError(f"data: frame {f}, channel {c}: {float(arr[f, c])!r} does not fit float32")
    if isinstance(sample_rate_hz, bool) or not isinstance(sample_rate_hz, (int, float, np.integer, np.floating)):
        raise RunError(f"sample_rate_hz: expected a number of samples per second, found {sample_rate_hz!r}")
    frames = arr.shape[0]
    lab = None if labels is None else _per_frame("labels", labels, frames)
    rep = None if reps is None else _per_frame("reps", reps, frames)
    if class_names is not None and (isinstance(class_names, str) or not all(isinstance(n, str) for n in class_names)):
        raise RunError("class_names: expected a list of strings")
    return _emg_hand.write_session(
        os.fspath(path),
        np.ascontiguousarray(arr, dtype=np.float32),
        lab,
        float(sample_rate_hz),
        rep,
        None if class_names is None else list(class_names),
        None if metadata is None else {str(k): str(v) for k, v in metadata.items()},
        int(chunk_frames),
        compression,
        source,
        units,
        None if mv_per_count is None else float(mv_per_count),
    )


def table1_spec() -> Dict[str, Any]:
    """The paper's Table I architecture as a dict (the engine's JSON model description)."""
    return json.loads(_emg_hand.table1_spec_json())


class Model:
    """A model running in the Rust engine."""

    def __init__(self, native: "_emg_hand.Model") -> None:
        self._m = native

    @classmethod
    def load(cls, path: str, threads: int = 1, max_batch: int = 64, precision: str = "f32", kernel: str = "auto") -> "Model | ClassicalModel":
        """Loads a model file of either family: a network's weights file written by ``save`` (or
        by the Rust side), or a classical model (``daemon fit``, ``ClassicalModel.save``), which
        comes back as a ``ClassicalModel`` with the same ``predict``, ``class_names``,
        ``sample_rate_hz`` and ``input_shape``. For a network, ``precision`` is
        ``"f32"``, ``"bf16"`` (bf16 weights and activations, f32 sums; on AMX where the CPU has
        it, emulated otherwise), ``"int8"`` (u8 x int8 products on the layers the engine quantizes,
        bf16 on the others; CPUs with AVX512_VNNI or AVX2) or ``"auto"`` (bf16 where an AVX-512
        kernel runs); ``kernel`` is ``"auto"``, ``"faer"``, ``"avx2"``, ``"avx512"``, ``"avx512bf16"``,
        ``"amx"``, ``"avx512vnni"`` or ``"avx2int8"`` (a kernel this CPU cannot run raises RunError)."""
        if _emg_hand.is_classical_file(str(path)):
            return ClassicalModel.load(str(path))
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


from .classical import fit_classical  # noqa: E402  (it needs the names above)
