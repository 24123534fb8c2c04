"""The engine's golden fixtures are reproducible from the script kept next to them."""
import json
import pathlib
import subprocess
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "crates" / "emg-cnn" / "tests" / "fixtures"


def test_make_tiny_reproduces_committed_fixtures(tmp_path):
    subprocess.run([sys.executable, str(FIXTURES / "make_tiny.py"), str(tmp_path)], check=True)
    for name in ["tiny", "tiny_f16"]:
        committed = load_file(FIXTURES / f"{name}.safetensors")
        fresh = load_file(tmp_path / f"{name}.safetensors")
        assert committed.keys() == fresh.keys()
        for key in committed:
            assert committed[key].dtype == fresh[key].dtype
            np.testing.assert_array_equal(committed[key], fresh[key])
        with safe_open(FIXTURES / f"{name}.safetensors", "np") as a, safe_open(tmp_path / f"{name}.safetensors", "np") as b:
            assert a.metadata() == b.metadata()
            spec = json.loads(a.metadata()["emg_cnn.spec"])
            assert spec["input"] == {"time": 9, "channels": 3}
        want = json.loads((FIXTURES / f"{name}.expected.json").read_text())
        got = json.loads((tmp_path / f"{name}.expected.json").read_text())
        assert want.keys() == got.keys() == {"inputs", "probabilities"}
        # The inputs are drawn from a seeded generator: the same bits on every machine.
        assert want["inputs"] == got["inputs"]
        # The float64 reference's last bits depend on which SIMD path numpy takes on this CPU
        # (seen: AVX-512 against AVX2 machines differ by 1-2 ulp), far below what the Rust tests
        # compare against (1e-5).
        np.testing.assert_allclose(got["probabilities"], want["probabilities"], rtol=1e-12, atol=0)


def test_expected_probabilities_are_distributions():
    for name in ["tiny", "tiny_f16"]:
        expected = json.loads((FIXTURES / f"{name}.expected.json").read_text())
        probs = np.array(expected["probabilities"])
        assert probs.shape == (5, 4)
        np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-12)
        # Not a degenerate fixture: the windows are classified differently.
        assert len({tuple(np.round(p, 6)) for p in probs}) == 5
