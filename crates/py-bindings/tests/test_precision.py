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


def test_int8_on_avx2_gives_the_vnni_kernels_bits_and_f32s_decisions():
    """`precision="int8"` on a CPU without AVX512_VNNI runs the AVX2 kernel; where a CPU runs
    both, they give the same bits (the engine's test checks that on odd shapes too)."""
    import platform

    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the int8 kernels are x86_64 only")
    data, _, _ = emg_hand.simulate(subject_seed=2, session_seed=6, reps=1, hold_s=1.0, rest_s=0.0)
    windows = np.stack([data[i : i + 200] for i in range(0, len(data) - 200, 100)])
    try:
        avx2 = emg_hand.Model.load(str(MODEL), precision="int8", kernel="avx2int8").predict(windows)
    except emg_hand.RunError:
        pytest.skip("this CPU has no AVX2 + FMA")
    p32 = emg_hand.Model.load(str(MODEL), precision="f32").predict(windows)
    assert np.all(np.isfinite(avx2))
    assert np.mean(p32.argmax(1) == avx2.argmax(1)) >= 0.97
    try:
        vnni = emg_hand.Model.load(str(MODEL), precision="int8", kernel="avx512vnni").predict(windows)
    except emg_hand.RunError:
        return
    assert np.array_equal(avx2, vnni)
