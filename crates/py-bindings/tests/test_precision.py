"""Both engine precisions from Python, on the shipped model."""
import pathlib

import numpy as np
import pytest

import emg_hand

MODEL = pathlib.Path(__file__).resolve().parents[3] / "models" / "table1-sim.safetensors"


def test_bf16_and_f32_agree_on_simulated_windows():
    f32 = emg_hand.Model.load(str(MODEL), precision="f32")
    bf16 = emg_hand.Model.load(str(MODEL), precision="bf16")
    data, labels, _ = emg_hand.simulate(subject_seed=1, session_seed=5, reps=1, hold_s=1.0, rest_s=0.0)
    windows = np.stack([data[i : i + 200] for i in range(0, len(data) - 200, 100)])
    p32, p16 = f32.predict(windows), bf16.predict(windows)
    assert p32.shape == p16.shape == (len(windows), 15)
    assert np.all(np.isfinite(p16))
    # Not the same bits (bf16 rounds), nearly the same decisions (see the model card).
    assert not np.array_equal(p32, p16)
    agree = np.mean(p32.argmax(1) == p16.argmax(1))
    assert agree >= 0.97, agree
    assert np.max(np.abs(p32 - p16)) < 0.2


def test_an_unknown_precision_or_kernel_is_refused():
    with pytest.raises(Exception, match="precision"):
        emg_hand.Model.load(str(MODEL), precision="f8")
    with pytest.raises(Exception, match="kernel"):
        emg_hand.Model.load(str(MODEL), kernel="gpu")
