"""The emg_hand Python package: engine parity with PyTorch and a NumPy reference, export
layouts, errors as exceptions, the voter, the simulator and MCAP sessions."""
import json
import math
import pathlib
import subprocess
import threading

import numpy as np
import pytest

import emg_hand
from emg_hand import Model, Voter, export, finger_table, simulate, table1_spec

ROOT = pathlib.Path(__file__).resolve().parents[3]

SMALL = {
    "input": {"time": 37, "channels": 3},
    "sample_rate_hz": 200.0,
    "units": "mV",
    "class_names": ["a", "b", "c", "d"],
    "layers": [
        {"type": "conv1d", "filters": 6, "kernel": 5, "stride": 2, "padding": "same", "activation": "relu"},
        {"type": "conv1d", "filters": 5, "kernel": 4, "stride": 2, "padding": "same", "activation": "relu"},
        {"type": "conv1d", "filters": 4, "kernel": 3, "stride": 1, "padding": "valid", "activation": "none"},
        {"type": "flatten"},
        {"type": "dropout"},
        {"type": "dense", "units": 7, "activation": "relu"},
        {"type": "dense", "units": 4, "activation": "none"},
        {"type": "softmax"},
    ],
}


def numpy_reference(spec, canonical, x):
    """float64 forward pass from the layer definitions (channels-last, canonical layouts)."""
    x = x.astype(np.float64)
    for i, l in enumerate(spec["layers"]):
        if l["type"] == "conv1d":
            w = canonical[f"layers.{i}.weight"].astype(np.float64)
            b = canonical[f"layers.{i}.bias"].astype(np.float64)
            t, k, s = x.shape[0], l["kernel"], l["stride"]
            if l["padding"] == "same":
                out = math.ceil(t / s)
                tot = max((out - 1) * s + k - t, 0)
                x = np.pad(x, ((tot // 2, tot - tot // 2), (0, 0)))
            else:
                out = (t - k) // s + 1
            x = np.stack([np.einsum("kc,kcf->f", x[o * s : o * s + k], w) + b for o in range(out)])
        elif l["type"] == "flatten":
            x = x.reshape(-1)
        elif l["type"] == "dense":
            x = x @ canonical[f"layers.{i}.weight"].astype(np.float64) + canonical[f"layers.{i}.bias"].astype(np.float64)
        elif l["type"] == "softmax":
            e = np.exp(x - x.max())
            x = e / e.sum()
        if l.get("activation") == "relu":
            x = np.maximum(x, 0)
    return x


def random_canonical(spec, seed=0):
    rng = np.random.default_rng(seed)
    shapes = {}
    t, c = spec["input"]["time"], spec["input"]["channels"]
    flat = None
    for i, l in enumerate(spec["layers"]):
        if l["type"] == "conv1d":
            shapes[f"layers.{i}.weight"] = (l["kernel"], c, l["filters"])
            shapes[f"layers.{i}.bias"] = (l["filters"],)
            t = math.ceil(t / l["stride"]) if l["padding"] == "same" else (t - l["kernel"]) // l["stride"] + 1
            c = l["filters"]
        elif l["type"] == "flatten":
            flat = t * c
        elif l["type"] == "dense":
            shapes[f"layers.{i}.weight"] = (flat, l["units"])
            shapes[f"layers.{i}.bias"] = (l["units"],)
            flat = l["units"]
    return {k: rng.uniform(-0.5, 0.5, s).astype(np.float32) for k, s in shapes.items()}


def test_keras_layout_matches_numpy_reference():
    arrays = random_canonical(SMALL, 1)
    # Keras get_weights() per Conv1D / Dense layer, in order: already canonical.
    keras_layers = [[arrays[f"layers.{i}.weight"], arrays[f"layers.{i}.bias"]] for i in (0, 1, 2, 5, 6)]
    m = Model.from_arrays(SMALL, export.from_keras_weights(SMALL, keras_layers), layout="keras")
    x = np.random.default_rng(2).uniform(-1, 1, (5, 37, 3)).astype(np.float32)
    got = m.predict(x)
    assert got.shape == (5, 4)
    for i in range(5):
        np.testing.assert_allclose(got[i], numpy_reference(SMALL, arrays, x[i]), atol=1e-5)
    # A single window gives [classes].
    assert m.predict(x[0]).shape == (4,)


def test_save_load_round_trip_and_metadata(tmp_path):
    arrays = random_canonical(SMALL, 3)
    m = Model.from_arrays(SMALL, arrays)
    p = tmp_path / "m.safetensors"
    m.save(str(p), "f32", {"note": "unit test"})
    back = Model.load(str(p))
    assert back.metadata["note"] == "unit test"
    assert back.spec == SMALL
    x = np.random.default_rng(4).standard_normal((3, 37, 3)).astype(np.float32)
    np.testing.assert_array_equal(back.predict(x), m.predict(x))
    np.testing.assert_array_equal(back.tensor("layers.0.weight"), arrays["layers.0.weight"])
    # The file is real safetensors: the Python safetensors package reads it.
    from safetensors import safe_open

    with safe_open(str(p), "np") as f:
        assert json.loads(f.metadata()["emg_cnn.spec"]) == SMALL
        # conv 3 leaves 8 steps x 4 filters = 32 flat inputs to the dense layer of 7 units
        assert f.get_tensor("layers.5.weight").shape == (32, 7)


def test_errors_are_exceptions_with_the_rust_message(tmp_path):
    arrays = random_canonical(SMALL, 0)
    arrays["layers.0.weight"] = arrays["layers.0.weight"].transpose(2, 1, 0).copy()
    with pytest.raises(emg_hand.ModelError, match=r"tensor layers.0.weight has shape \[6, 3, 5\], expected \[5, 3, 6\]"):
        Model.from_arrays(SMALL, arrays)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{")
    with pytest.raises(emg_hand.ModelError, match="bad.safetensors: not a valid safetensors file"):
        Model.load(str(bad))
    m = Model.from_arrays(SMALL, random_canonical(SMALL, 0))
    with pytest.raises(emg_hand.RunError, match=r"input has shape \[36, 3\], expected \[37, 3\] or \[N, 37, 3\]"):
        m.predict(np.zeros((36, 3), np.float32))
    with pytest.raises(emg_hand.VoterError, match="FIFO size must be odd"):
        Voter(4)
    with pytest.raises(emg_hand.SessionError, match="not an MCAP file"):
        emg_hand.read_session(str(bad))
    assert issubclass(emg_hand.RunError, emg_hand.EmgHandError)


def test_predict_releases_the_interpreter():
    model = Model.from_arrays(table1_spec(), random_canonical(table1_spec(), 5), max_batch=8)
    x = np.random.default_rng(0).standard_normal((8, 200, 8)).astype(np.float32) * 0.1
    ticks = []
    stop = threading.Event()

    def ticker():
        while not stop.is_set():
            ticks.append(1)
            stop.wait(0.001)

    t = threading.Thread(target=ticker)
    t.start()
    for _ in range(3):
        model.predict(x)
    stop.set()
    t.join()
    # With the GIL held for ~0.1 s per call the ticker would barely run.
    assert len(ticks) > 20


def test_voter_and_table():
    assert Voter.vote_sequence([1, 1, 2, 1, 2, 2, 2], 5, 15) == [1, 1, 2, 1, 1, 2, 2]
    v = Voter(3, 15, reject_below=0.6, rest_class=0)
    assert v.push_probabilities([0.05] * 14 + [0.3])[0] == 0  # rejected -> rest class 0
    # Without a rest class a rejected window is no class (the hand relaxes), never class 0.
    u = Voter(3, 15, reject_below=0.6)
    assert u.push_probabilities([0.05] * 14 + [0.3]) == (None, False)
    assert u.push_probabilities([0.0] * 14 + [1.0]) == (14, False)
    table = finger_table()
    assert table[9] == ("Hand Close", [1.0] * 5)
    assert finger_table(verbatim=True)[9][1] == [0.0] * 5


def test_simulator_labels_and_reps():
    data, labels, reps = simulate(subject_seed=3, reps=2, hold_s=0.5, rest_s=0.25)
    assert data.shape == (2 * 15 * 1500, 8) and data.dtype == np.float32
    assert set(np.unique(labels)) == set(range(-1, 15))
    assert set(np.unique(reps[labels >= 0])) == {0, 1}
    again, _, _ = simulate(subject_seed=3, reps=2, hold_s=0.5, rest_s=0.25)
    np.testing.assert_array_equal(data, again)


def test_read_session_arrays(tmp_path):
    exe = ROOT / "target" / "debug" / "examples" / "record_sim"
    assert exe.exists(), "cargo test --workspace builds the record_sim example"
    out = tmp_path / "s.mcap"
    subprocess.run([str(exe), str(out), "--seconds", "1.5"], check=True)
    s = emg_hand.read_session(str(out))
    assert s["data"].shape == (3000, 8)
    assert s["complete"] and s["lost_bytes"] == 0
    assert (np.diff(s["seq"]) == 1).all()
    assert set(np.unique(s["labels"])) == set(range(15))
    assert len(s["events"]) == 15 and s["events"][0]["kind"] == "label"
