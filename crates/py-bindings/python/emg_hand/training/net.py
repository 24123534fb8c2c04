"""The network a spec describes, in PyTorch: ``SpecNet`` (training layout in, the engine's
weights out and back) and the spec file it is built from."""
from __future__ import annotations

import json
import math
from typing import Any, Dict, List, Mapping, Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .. import Model
from ..export import canonical_to_torch, from_torch_state_dict
from .._emg_hand import ModelError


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
        sd = {k: v.detach().float().cpu().clone() for k, v in self.state_dict().items()}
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


def load_spec(path: str) -> Dict[str, Any]:
    """An engine spec from a JSON file; a missing or mistyped field is named with the file."""
    try:
        with open(path) as f:
            spec = json.load(f)
    except (OSError, ValueError) as e:
        raise ModelError(f"{path}: not a readable JSON engine spec: {e}") from None
    need = {"input": dict, "sample_rate_hz": (int, float), "class_names": list, "layers": list}
    for key, typ in need.items():
        if not isinstance(spec.get(key), typ):
            raise ModelError(f"{path}: field `{key}` is missing or has the wrong type (see emg_hand.table1_spec())")
    for key in ("time", "channels"):
        if not isinstance(spec["input"].get(key), int) or spec["input"][key] < 1:
            raise ModelError(f"{path}: field `input.{key}` must be a positive integer, found {spec['input'].get(key)!r}")
    # The layers themselves (kinds, shapes) are checked by the engine when the model is built.
    return spec
