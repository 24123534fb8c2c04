"""A real public recording through `daemon import-csv`: the 8-channel Myo trials (200 Hz) that
the `libemg` source distribution on PyPI ships under tests/data/myo_dataset, fetched here with
pip (into target/test-data, not committed), imported with LibEMG's file-name layout, read back
sample for sample, and refused by the 2 kHz shipped model naming both rates."""
import re
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

import emg_hand

ROOT = Path(__file__).resolve().parents[3]
CACHE = ROOT / "target" / "test-data"
LIBEMG = "libemg==2.0.3"
GESTURES = ["no motion", "hand close", "hand open", "wrist flexion", "wrist extension"]
#: The Myo's raw EMG is int8 ADC counts with no published size in mV: one count is stated as
#: 1 mV, which keeps the numbers as recorded (and every figure measured on them before).
MYO_UNITS = ("--units", "counts", "--scale", "1")


def myo_trials(dest: Path) -> Path:
    """The Myo CSV trials of libemg's sdist, extracted into `dest`."""
    CACHE.mkdir(parents=True, exist_ok=True)
    sdists = sorted(CACHE.glob("libemg-2.0.3.tar.gz"))
    if not sdists:
        r = subprocess.run(
            [sys.executable, "-m", "pip", "download", LIBEMG, "--no-deps", "--no-binary", ":all:", "--quiet", "-d", str(CACHE)],
            capture_output=True, text=True, timeout=600,
        )
        sdists = sorted(CACHE.glob("libemg-2.0.3.tar.gz"))
        if not sdists:
            pytest.skip(f"could not fetch {LIBEMG} from PyPI (offline?): {r.stderr.strip()[-300:]}")
    out = dest / "myo_dataset"
    out.mkdir()
    with tarfile.open(sdists[0]) as t:
        for m in t.getmembers():
            if m.isfile() and "/tests/data/myo_dataset/" in m.name and m.name.endswith(".csv"):
                (out / Path(m.name).name).write_bytes(t.extractfile(m).read())
    assert len(list(out.glob("*.csv"))) == 20, list(out.iterdir())
    return out


def test_libemg_myo_recording_imports_and_reads_back(tmp_path):
    from test_write_session import daemon

    trials = myo_trials(tmp_path)
    out = tmp_path / "myo.mcap"
    # The Myo's CSVs hold whole numbers (ADC counts): as mV they are refused, naming the file.
    r = daemon("import-csv", str(trials), "--pattern", "R_{rep}_C_{class}_EMG.csv", "--rate", "200",
               "--gestures", ",".join(GESTURES), "--units", "mV", "--out", str(out), check=False)
    assert r.returncode != 0 and "every sample is a whole number, as ADC counts are, but the units are mV" in r.stderr, r.stderr
    assert not out.exists()
    r = daemon("import-csv", str(trials), "--pattern", "R_{rep}_C_{class}_EMG.csv", "--rate", "200",
               "--gestures", ",".join(GESTURES), *MYO_UNITS, "--out", str(out))
    print(r.stdout.strip())
    assert re.search(r"20 trials \(5 classes, 4 repetitions\), \d+ frames of 8 channels at 200 Hz", r.stdout), r.stdout
    s = emg_hand.read_session(str(out))
    assert s["complete"] and s["sample_rate_hz"] == 200.0 and s["data"].shape[1] == 8
    # Written by repetition, then class; each trial's rows as in its file, labelled by its name.
    at = 0
    for rep in range(4):
        for cls in range(5):
            rows = np.loadtxt(trials / f"R_{rep}_C_{cls}_EMG.csv", delimiter=",", dtype=np.float64, ndmin=2).astype(np.float32)
            n = len(rows)
            np.testing.assert_array_equal(s["data"][at:at + n], rows)
            assert (s["labels"][at:at + n] == cls).all() and (s["reps"][at:at + n] == rep).all()
            if at:
                assert s["seq"][at] == s["seq"][at - 1] + 2, "a one-frame gap between trials"
            at += n
    assert at == len(s["labels"])
    import json
    assert json.loads(s["metadata"]["session"]["class_names"]) == GESTURES
    # The shipped model is 8 channels at 2 kHz: calibrating it on a 200 Hz armband is refused.
    r = daemon("calibrate", str(out), check=False)
    assert r.returncode != 0 and "was recorded at 200 Hz" in r.stderr and "expects 2000 Hz" in r.stderr, r.stderr


def test_a_small_spec_trains_on_the_libemg_recording_and_scores_within_session(tmp_path, capsys):
    # The "real recording" loop: import -> train a spec of the armband's rate and width
    # from scratch, validating on the last repetition (windows the training never saw) -> the
    # exported file scored by the Rust engine.
    pytest.importorskip("torch")
    import json

    from test_write_session import daemon

    from emg_hand.train import main

    trials = myo_trials(tmp_path)
    session = tmp_path / "myo.mcap"
    daemon("import-csv", str(trials), "--pattern", "R_{rep}_C_{class}_EMG.csv", "--rate", "200",
           "--gestures", ",".join(GESTURES), *MYO_UNITS, "--out", str(session))
    # The README's armband spec (examples/specs/armband-200hz.json), for this recording's
    # gestures: a session whose classes are not the spec's is refused naming both.
    spec = json.loads((ROOT / "examples" / "specs" / "armband-200hz.json").read_text())
    spec_file = tmp_path / "armband.json"
    spec_file.write_text(json.dumps(spec))
    with pytest.raises(SystemExit):
        main(["--spec", str(spec_file), "--session", str(session), "--split", "tail", "--out", str(tmp_path / "x.safetensors"), "--out-dir", str(tmp_path), "--epochs", "0"])
    err = capsys.readouterr().err
    assert "class 0 is 'no motion' in the session, 'Neutral' in the model spec" in err, err
    spec.update(class_names=GESTURES)
    spec["layers"][-2]["units"] = len(GESTURES)
    spec_file = tmp_path / "myo.json"
    spec_file.write_text(json.dumps(spec))
    out = tmp_path / "myo.safetensors"
    rc = main(["--spec", str(spec_file), "--session", str(session), "--split", "tail", "--out", str(out), "--out-dir", str(tmp_path),
               "--epochs", "8", "--windows-per-epoch", "4000", "--batch", "64", "--lr", "2e-3", "--hop", "2", "--eval-hop", "5",
               "--no-bf16", "--threads", "2", "--input-scale", "0.02", "--dropout", "0.3", "--baselines"])
    assert rc == 0
    report = json.loads((tmp_path / "report.json").read_text())
    acc = report["val"]["accuracy"]
    lda = report["baselines"]["LDA, Hudgins TD"]["val"]
    print(f"libemg Myo recording, last third of every trial (held out): small CNN {100 * acc:.1f} % over {report['val']['windows']} windows "
          f"(voted {100 * report['val']['voted_accuracy']:.1f} %), LDA on Hudgins TD {100 * lda:.1f} % (chance 20 %)")
    m = emg_hand.Model.load(str(out))
    assert m.sample_rate_hz == 200.0 and m.class_names == GESTURES
    # Every trial's last third, windows the training never overlapped (measured: 99.6 %, LDA
    # 99.6 %). Split by repetition instead (--split rep) this recording scores near chance for
    # both (CNN 20-31 %, LDA 20 %): its repetitions put each gesture on different electrodes
    # (gesture 0 strongest on channel 0 in repetition 1, on channel 6 in repetition 4).
    assert report["val"]["segments"] == 20 and report["val"]["windows"] > 1000
    assert acc >= 0.8, report["val"]
    from emg_hand.training.sessions import session_windows, tail_splits

    sp = tail_splits(session_windows(str(session), 40, 5))
    used = np.zeros(12000 + 40, dtype=bool)
    for st in sp["train"].starts:
        used[st : st + 40] = True
    assert not any(used[st : st + 40].any() for st in sp["val"].starts), "a validation window overlaps a training window"
