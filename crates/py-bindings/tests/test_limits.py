"""Model loading is bounded: a max_batch whose session would exceed the engine's memory limit
(4 GiB by default) raises RunError naming max_batch and the limit instead of aborting the
interpreter on the allocation."""
import pathlib

import numpy as np
import pytest

import emg_hand
from emg_hand import Model, RunError

ROOT = pathlib.Path(__file__).resolve().parents[3]
TINY = ROOT / "crates" / "emg-cnn" / "tests" / "fixtures" / "tiny.safetensors"


def test_huge_max_batch_raises_value_error_naming_it_and_the_limit():
    with pytest.raises(RunError, match=r"max_batch 1099511627776 needs .* above the limit of 4294967296 bytes"):
        Model.load(str(TINY), max_batch=2**40)
    # The interpreter is still alive and a sane max_batch works.
    m = Model.load(str(TINY), max_batch=4)
    out = m.predict(np.zeros((5, 9, 3), np.float32))
    assert out.shape == (5, 4)
    np.testing.assert_allclose(out.sum(axis=1), 1.0, rtol=1e-5)


def test_huge_threads_raise_value_error():
    with pytest.raises(RunError, match=r"threads 1099511627776 is above the limit of 1024"):
        Model.load(str(TINY), threads=2**40)


def test_the_limit_error_is_not_a_model_error():
    # A bad size is a caller's RunError; a bad file stays a ModelError.
    with pytest.raises(RunError) as info:
        Model.load(str(TINY), max_batch=2**62)
    assert not isinstance(info.value, emg_hand.ModelError)
    assert "max_batch 4611686018427387904" in str(info.value)
