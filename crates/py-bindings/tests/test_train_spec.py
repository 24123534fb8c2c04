"""Training on sessions with any engine spec: an 8-channel 200 Hz armband with a 40-sample
window, trained from scratch on a written session split by repetition, exported, run by the
Rust engine and by the daemon on a session of the same rate; mismatches refused naming both."""
import json
import pathlib
import re
import subprocess

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from emg_hand import Model, simulate, table1_spec, write_session  # noqa: E402
from emg_hand.training.net import load_spec  # noqa: E402
from emg_hand.train import main  # noqa: E402
from emg_hand.training.sessions import split_sessions  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[3]
DAEMON = ROOT / "target" / "debug" / "daemon"
RATE = 200.0


def armband_spec():
    return {
        "input": {"time": 40, "channels": 8},
        "sample_rate_hz": RATE,
        "units": "mV",
        "class_names": table1_spec()["class_names"],
        "layers": [
            {"type": "conv1d", "filters": 32, "kernel": 8, "stride": 2, "padding": "same", "activation": "relu"},
            {"type": "conv1d", "filters": 32, "kernel": 4, "stride": 2, "padding": "same", "activation": "relu"},
            {"type": "flatten"},
            {"type": "dense", "units": 64, "activation": "relu"},
            {"type": "dropout"},
            {"type": "dense", "units": 15, "activation": "none"},
            {"type": "softmax"},
        ],
    }


def session(path, subject, sess, reps, hold_s, rest_s):
    data, labels, rep = simulate(subject_seed=subject, session_seed=sess, reps=reps, hold_s=hold_s, rest_s=rest_s, sample_rate_hz=RATE, channels=8)
    write_session(str(path), data, labels, RATE, reps=rep.astype(np.int64), class_names=table1_spec()["class_names"])
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("spec")
    spec_file = d / "armband.json"
    spec_file.write_text(json.dumps(armband_spec()))
    train_session = session(d / "train.mcap", 1, 1, 3, 6.0, 0.5)
    out = d / "armband.safetensors"
    rc = main([
        "--spec", str(spec_file), "--session", str(train_session), "--split", "rep", "--out", str(out),
        "--out-dir", str(d), "--epochs", "10", "--windows-per-epoch", "10000", "--batch", "64", "--lr", "3e-3",
        "--hop", "2", "--eval-hop", "5", "--no-bf16", "--threads", "2", "--input-scale", "10",
    ])
    assert rc == 0
    return d, spec_file, train_session, out


def test_a_spec_trains_from_scratch_on_a_session_split_by_repetition(trained):
    d, _, _, out = trained
    report = json.loads((d / "report.json").read_text())
    assert report["data"]["split"] == "rep"
    m = Model.load(str(out))
    assert m.input_shape == (40, 8) and m.sample_rate_hz == RATE
    # Validation is the session's third repetition: windows the training never saw.
    # Measured: window accuracy 0.89 on it (chance 1/15).
    assert report["val"]["accuracy"] >= 0.7, report["val"]


def test_the_repetition_split_validates_on_the_last_repetition_only(trained):
    _, spec_file, train_session, _ = trained
    sp = split_sessions([str(train_session)], "rep", 40, 5, load_spec(str(spec_file)))
    assert len(sp["train"]) > 1.5 * len(sp["val"]) > 0
    assert set(np.unique(sp["val"].labels)) == set(range(15))
    tr = np.zeros(len(sp["train"].data), dtype=bool)
    for st in sp["train"].starts:
        tr[st : st + 40] = True
    assert not any(tr[st : st + 40].any() for st in sp["val"].starts)


def test_the_daemon_runs_the_armband_model_on_a_session_of_its_rate(trained, tmp_path):
    if not DAEMON.exists():
        pytest.fail(f"{DAEMON} is missing: run `cargo test --workspace` (it builds the daemon) first")
    _, _, _, out = trained
    play = session(tmp_path / "later.mcap", 1, 2, 1, 0.8, 0.2)  # a later session, 15 s
    cfg = tmp_path / "armband.toml"
    cfg.write_text(f'[model]\npath = "{out}"\n[window]\nhop = 20\n[source]\nkind = "file"\n[source.file]\npath = "{play}"\n')
    r = subprocess.run([str(DAEMON), "--config", str(cfg), "--quiet", "--instance", f"armband{np.random.randint(1 << 30)}"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = re.search(r"stopped: (\d+) windows, accuracy ([\d.]+) %", r.stdout)
    assert m, r.stdout
    # 15 s at a 100 ms hop (one window per 20-frame chunk); window accuracy on a new session of the training subject (the
    # session's transitions included, 0.8 s holds). Measured: 64.7 %; chance is 6.7 %.
    assert int(m.group(1)) > 100, r.stdout
    assert float(m.group(2)) >= 35.0, r.stdout


def test_a_session_of_another_rate_or_width_is_refused_naming_both(trained, tmp_path, capsys):
    _, spec_file, train_session, _ = trained
    spec = armband_spec()
    spec["sample_rate_hz"] = 2000.0
    other = tmp_path / "table1-rate.json"
    other.write_text(json.dumps(spec))
    with pytest.raises(SystemExit):
        main(["--spec", str(other), "--session", str(train_session), "--out", str(tmp_path / "x.safetensors"), "--out-dir", str(tmp_path), "--epochs", "0"])
    assert "has 200 samples/s, the model spec 2000" in capsys.readouterr().err
    spec = armband_spec()
    spec["input"]["channels"] = 4
    other.write_text(json.dumps(spec))
    with pytest.raises(SystemExit):
        main(["--spec", str(other), "--session", str(train_session), "--out", str(tmp_path / "x.safetensors"), "--out-dir", str(tmp_path), "--epochs", "0"])
    assert "has 8 channels, the model spec 4" in capsys.readouterr().err
    (tmp_path / "broken.json").write_text('{"input": {"time": 40}}')
    with pytest.raises(SystemExit):
        main(["--spec", str(tmp_path / "broken.json"), "--out", str(tmp_path / "x.safetensors"), "--epochs", "0"])
    assert "broken.json: field `sample_rate_hz` is missing" in capsys.readouterr().err


def test_autocast_follows_the_cpu(tmp_path, capsys):
    """bf16 autocast only where the CPU multiplies bf16 in hardware (emulated bf16 trains about
    3x slower than float32); `--bf16 on|off` overrides, and contradicting switches are refused."""
    from emg_hand.training.net import cpu_has_native_bf16

    flags = set()
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("flags"):
                flags.update(line.split(":", 1)[1].split())
        assert cpu_has_native_bf16() == bool({"amx_tile", "avx512_bf16"} & flags)
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "m.safetensors"), "--bf16", "on", "--no-bf16", "--epochs", "0"])
    assert "contradict" in capsys.readouterr().err
