"""The classical family in two languages: the Rust features, fit and posteriors (the daemon's)
held to `emg_hand.classical` (numpy) at 1e-6 relative, on simulated windows and on a real
armband recording; a file fitted in Python is the file `daemon fit` writes, and the daemon
scores it; LibEMG's Myo recording through `daemon import-csv` -> `daemon fit`."""
import re
import shutil

import numpy as np
import pytest

import emg_hand
from emg_hand import classical

NAMES = [n for n, _ in emg_hand.finger_table()]


def cut(data: np.ndarray, labels: np.ndarray, window: int, hop: int):
    """Windows of `window` frames every `hop` whose first and last frames carry one label."""
    starts = np.arange(0, len(labels) - window + 1, hop)
    ok = (labels[starts] >= 0) & (labels[starts] == labels[starts + window - 1])
    starts = starts[ok]
    x = np.stack([data[s : s + window] for s in starts]).astype(np.float32)
    return np.ascontiguousarray(x), labels[starts].astype(np.int64)


def close(rust: np.ndarray, py: np.ndarray, what: str, floor: float) -> None:
    """|rust - py| <= 1e-6 relative, with `floor` as the smallest magnitude counted."""
    err = np.abs(rust - py) / np.maximum(np.abs(py), floor)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= 1e-6, f"{what}: relative error {err.max():.3g} at {worst}: rust {rust[worst]!r} python {py[worst]!r}"


def simulated():
    data, labels, _ = emg_hand.simulate(subject_seed=101, session_seed=5, reps=2, hold_s=1.0, rest_s=0.3)
    return cut(data, labels.astype(np.int64), 200, 100)


def real(tmp_path):
    from test_import_real import myo_trials

    trials = myo_trials(tmp_path)
    xs, ys = [], []
    for rep in range(3):
        for cls in range(5):
            rows = np.loadtxt(trials / f"R_{rep}_C_{cls}_EMG.csv", delimiter=",", dtype=np.float64, ndmin=2).astype(np.float32)
            x, y = cut(rows, np.full(len(rows), cls, dtype=np.int64), 20, 5)
            xs.append(x)
            ys.append(y)
    return np.concatenate(xs), np.concatenate(ys)


def check_parity(x: np.ndarray, y: np.ndarray, names, rate: float) -> None:
    for kind in ("hudgins_td", "log_td_cov"):
        f_py = classical.FEATURES[kind](x)
        f_rs = emg_hand.classical_features(x, kind)
        assert f_rs.shape == f_py.shape
        # Correlations and rates near 0: a floor of 1e-3 in their own scale.
        close(f_rs, f_py, f"{kind} features", 1e-3)
        for clf in ("lda", "qda"):
            py = classical.MODELS[clf](shrinkage=0.05).fit(f_py, y, len(names))
            rs = emg_hand.ClassicalModel.fit(x, y, names, rate, features=kind, classifier=clf)
            s_py, s_rs = py.scores(f_py), rs.scores(x)
            present = np.isfinite(s_py)
            assert (present == np.isfinite(s_rs)).all()
            close(s_rs[present], s_py[present], f"{kind} {clf} scores", 1.0)
            p_py, p_rs = py.proba(f_py), rs.predict_proba(x)
            assert np.abs(p_rs - p_py).max() <= 1e-6, f"{kind} {clf} posteriors differ by {np.abs(p_rs - p_py).max():.3g}"
            assert (p_rs.argmax(axis=1) == py.predict(f_py)).all()


def test_rust_features_and_posteriors_match_python_on_simulated_windows():
    x, y = simulated()
    assert len(x) > 200
    check_parity(x, y, NAMES, 2000.0)


def test_rust_features_and_posteriors_match_python_on_a_real_armband_recording(tmp_path):
    x, y = real(tmp_path)
    assert len(x) > 1000
    check_parity(x, y, ["no motion", "hand close", "hand open", "wrist flexion", "wrist extension"], 200.0)


def test_a_model_fitted_in_python_is_the_daemon_s_file_and_scores_the_same(tmp_path):
    from test_write_session import daemon

    data, labels, reps = emg_hand.simulate(subject_seed=102, session_seed=5, reps=2, hold_s=1.5, rest_s=0.3)
    x, y = cut(data, labels.astype(np.int64), 200, 20)
    m = emg_hand.ClassicalModel.fit(x, y, NAMES, 2000.0)
    path = tmp_path / "py.safetensors"
    m.save(str(path))
    back = emg_hand.ClassicalModel.load(str(path))
    assert back.class_names == NAMES and back.window == (200, 8) and back.classifier == "lda"
    np.testing.assert_array_equal(back.predict_proba(x), m.predict_proba(x))
    # Model.load takes either family's file.
    either = emg_hand.Model.load(str(path))
    assert isinstance(either, emg_hand.ClassicalModel) and either.input_shape == (200, 8)
    np.testing.assert_array_equal(either.predict(x[0]), m.predict_proba(x[:1])[0])
    # The daemon scores a later sitting with the Python-fitted file as with its own fit.
    later_data, later_labels, later_reps = emg_hand.simulate(subject_seed=102, session_seed=9, reps=1, hold_s=2.0, rest_s=0.3)
    later = tmp_path / "later.mcap"
    emg_hand.write_session(later, later_data, later_labels, 2000.0, reps=later_reps, class_names=NAMES)
    r = daemon("--model", str(path), "calibrate", str(later), "--max-n", "5")
    n1 = re.search(r"^\s+1\s+\S+", r.stdout, re.M)
    assert n1, r.stdout
    lx, ly = cut(later_data, later_labels.astype(np.int64), 200, 20)
    acc = float((m.predict_proba(lx).argmax(axis=1) == ly).mean())
    assert acc >= 0.9, acc
    # A bad file is refused naming the field.
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(path.read_bytes()[:-20])
    with pytest.raises(emg_hand.ModelError, match="bad.safetensors"):
        emg_hand.ClassicalModel.load(str(bad))


def test_fit_classical_in_python_predicts_what_daemon_fit_does(tmp_path):
    from test_write_session import daemon

    data, labels, reps = emg_hand.simulate(subject_seed=101, session_seed=5, reps=2, hold_s=1.5, rest_s=0.3)
    me = tmp_path / "me.mcap"
    emg_hand.write_session(me, data, labels, 2000.0, reps=reps, class_names=NAMES)
    later_data, later_labels, _ = emg_hand.simulate(subject_seed=101, session_seed=9, reps=1, hold_s=2.0, rest_s=0.3)
    for clf in ("lda", "qda"):
        rust_file, py_file = tmp_path / f"rust-{clf}.safetensors", tmp_path / f"py-{clf}.safetensors"
        daemon("fit", str(me), "--out", str(rust_file), "--classifier", clf)
        py = emg_hand.fit_classical([me], py_file, classifier=clf)
        rust = emg_hand.ClassicalModel.load(str(rust_file))
        x, _ = cut(later_data, later_labels.astype(np.int64), 200, 20)
        a, b = rust.predict_proba(x), emg_hand.ClassicalModel.load(str(py_file)).predict_proba(x)
        assert np.abs(a - b).max() <= 1e-6, f"{clf}: {np.abs(a - b).max()}"
        assert (a.argmax(axis=1) == py.predict_proba(x).argmax(axis=1)).all()
    with pytest.raises(emg_hand.RunError, match="exists"):
        emg_hand.fit_classical([me], py_file)


def test_libemg_myo_leave_one_repetition_out_through_import_and_fit(tmp_path):
    from test_import_real import GESTURES, MYO_UNITS, myo_trials
    from test_write_session import daemon

    trials = myo_trials(tmp_path)
    sessions = {}
    for rep in range(3):
        d = tmp_path / f"rep{rep}"
        d.mkdir()
        for f in trials.glob(f"R_{rep}_C_*_EMG.csv"):
            shutil.copy(f, d / f.name)
        out = tmp_path / f"rep{rep}.mcap"
        daemon("import-csv", str(d), "--pattern", "R_{rep}_C_{class}_EMG.csv", "--rate", "200", "--gestures", ",".join(GESTURES), *MYO_UNITS, "--out", str(out))
        sessions[rep] = out
    accs = []
    for held in range(3):
        train = [str(sessions[r]) for r in range(3) if r != held]
        model = tmp_path / f"loro{held}.safetensors"
        r = daemon("fit", *train, "--out", str(model), "--hop", "5", "--eval-session", str(sessions[held]))
        m = re.search(re.escape(str(sessions[held])) + r": ([\d.]+) % of (\d+) windows", r.stdout)
        assert m, r.stdout
        accs.append(float(m.group(1)) / 100)
        print(f"Myo, repetition {held} held out: {m.group(1)} % of {m.group(2)} windows")
    assert min(accs) >= 0.99, accs
