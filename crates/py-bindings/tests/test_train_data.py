"""What training takes from a session (issue 32): class names and units checked against the
spec, naming the first difference; `--split none`; a session both trained and evaluated on
refused; no "before" for a run from scratch; threads bounded by the cores the process may use;
two trials of one gesture in a row never windowed across the join."""
import json

import numpy as np
import pytest

pytest.importorskip("torch")

from emg_hand import read_session, simulate, table1_spec, write_session  # noqa: E402
from emg_hand.training.sessions import check_session_fits, session_windows, split_sessions  # noqa: E402
from emg_hand.training.windows import input_scale_of  # noqa: E402
from emg_hand.train import main  # noqa: E402
from emg_hand.training.loop import training_threads  # noqa: E402
import emg_hand  # noqa: E402

RATE = 200.0


def spec(names=None):
    s = json.loads(json.dumps(table1_spec()))
    s.update(input={"time": 40, "channels": 8}, sample_rate_hz=RATE, units="mV")
    s["layers"] = [
        {"type": "conv1d", "filters": 8, "kernel": 8, "stride": 4, "padding": "same", "activation": "relu"},
        {"type": "flatten"},
        {"type": "dense", "units": 15, "activation": "none"},
        {"type": "softmax"},
    ]
    if names is not None:
        s["class_names"] = names
    return s


def session(path, seed, names=None):
    data, labels, reps = simulate(subject_seed=1, session_seed=seed, reps=2, hold_s=1.0, rest_s=0.2, sample_rate_hz=RATE, channels=8)
    write_session(str(path), data, labels, RATE, reps=reps.astype(np.int64), class_names=names or table1_spec()["class_names"])
    return str(path)


def test_a_session_naming_other_classes_or_units_is_refused_naming_both(tmp_path):
    names = table1_spec()["class_names"]
    other = list(names)
    other[3], other[4] = other[4], other[3]
    p = session(tmp_path / "other.mcap", 5, other)
    s = read_session(p)
    with pytest.raises(emg_hand.SessionError, match=f"class 3 is '{other[3]}' in the session, '{names[3]}' in the model spec"):
        check_session_fits(p, s, spec())
    with pytest.raises(emg_hand.SessionError, match=r"the session names 15 classes .*, the model spec has 7"):
        check_session_fits(p, s, spec(other[:7]))
    with pytest.raises(emg_hand.SessionError, match="the session holds mV, the model spec takes uV"):
        check_session_fits(p, s, dict(spec(other), units="uV"))
    check_session_fits(p, s, spec(other))


def test_split_none_trains_on_every_session_and_a_session_twice_is_refused(tmp_path, capsys):
    a, b = session(tmp_path / "a.mcap", 5), session(tmp_path / "b.mcap", 6)
    sp = split_sessions([a, b], "none", 40, 5, spec())
    assert len(sp["val"]) == 0 and len(sp["train"]) == len(session_windows(a, 40, 5)) + len(session_windows(b, 40, 5))
    spec_file = tmp_path / "s.json"
    spec_file.write_text(json.dumps(spec()))
    common = ["--spec", str(spec_file), "--out-dir", str(tmp_path), "--epochs", "1", "--windows-per-epoch", "200", "--batch", "32",
              "--hop", "5", "--eval-hop", "10", "--no-bf16", "--threads", "1", "--val-windows", "50"]
    for args in (["--session", a, "--eval-session", a], ["--session", a, str(tmp_path / "." / "a.mcap"), "--split", "session"]):
        with pytest.raises(SystemExit):
            main(common + args + ["--out", str(tmp_path / "x.safetensors")])
        assert "is given twice" in capsys.readouterr().err
    out = tmp_path / "none.safetensors"
    assert main(common + ["--session", a, "--split", "none", "--eval-session", b, "--out", str(out)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["data"]["split"] == "none" and "new_session" in report and "val" not in report
    assert "before" not in report, "a run from scratch has nothing to compare against"
    # No --input-scale: 1 / the RMS of the training windows, recorded in the file.
    from safetensors import safe_open

    with safe_open(str(out), "np") as f:
        meta = f.metadata()
    want = input_scale_of(split_sessions([a], "none", 40, 5, spec())["train"])
    assert float(meta["input_scale"]) == want == report["input_scale"] and 1.0 < want < 100.0, (meta["input_scale"], want)


def test_threads_are_bounded_by_the_cores_the_process_may_use(capsys):
    import os

    cores = len(os.sched_getaffinity(0))
    assert training_threads(1) == 1
    assert training_threads(cores + 7) == cores
    assert f'"asked": {cores + 7}' in capsys.readouterr().err
    with pytest.raises(emg_hand.RunError, match="at least 1"):
        training_threads(0)


def test_two_trials_of_one_gesture_in_a_row_are_never_windowed_across(tmp_path):
    # Two repetitions of gesture 2 back to back, 1 s each: every window lies inside one.
    data = np.random.default_rng(0).normal(0, 0.1, size=(400, 8)).astype(np.float32)
    labels = np.full(400, 2, np.int64)
    reps = np.repeat([0, 1], 200).astype(np.int64)
    p = tmp_path / "two.mcap"
    write_session(str(p), data, labels, RATE, reps=reps, class_names=table1_spec()["class_names"])
    w = session_windows(str(p), 40, 5)
    assert len(w) == 2 * ((200 - 40) // 5 + 1)
    assert not any(st < 200 < st + 40 for st in w.starts), "a window across the join"
