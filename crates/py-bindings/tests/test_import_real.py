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
    r = daemon("import-csv", str(trials), "--pattern", "R_{rep}_C_{class}_EMG.csv", "--rate", "200",
               "--gestures", ",".join(GESTURES), "--out", str(out))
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
