"""emg_hand.write_session: NumPy arrays -> an MCAP session in the daemon's layout, written by the
Rust recorder, read back by emg_hand.read_session (the Rust reader), by the `mcap` package, and
by the daemon's `calibrate` and `replay` commands."""
import json
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import emg_hand
from emg_hand import RunError, SessionError

ROOT = Path(__file__).resolve().parents[3]
NAMES = [name for name, _ in emg_hand.finger_table()]


def simulated(subject_seed=3, session_seed=5, reps=2, hold_s=0.4, rest_s=0.1):
    return emg_hand.simulate(subject_seed=subject_seed, session_seed=session_seed, reps=reps, hold_s=hold_s, rest_s=rest_s)


def test_round_trip_samples_labels_and_repetitions(tmp_path):
    data, labels, reps = simulated()
    p = tmp_path / "s.mcap"
    w = emg_hand.write_session(p, data, labels, 2000.0, reps=reps, class_names=NAMES, metadata={"subject": "3"})
    n = len(labels)
    assert w["frames"] == n and w["labelled"] == int((labels >= 0).sum())
    # A `trial` event starts each run of one repetition (every hold here: rest lies between).
    runs = int(((reps >= 0) & np.concatenate([[True], reps[1:] != reps[:-1]])).sum())
    assert runs == 2 * 15 and w["trials"] == runs and w["chunks"] == -(-n // 20)
    s = emg_hand.read_session(str(p))
    assert s["complete"] and s["lost_bytes"] == 0
    assert s["sample_rate_hz"] == 2000.0
    np.testing.assert_array_equal(s["data"], data)  # float32 bit for bit
    np.testing.assert_array_equal(s["labels"], labels)
    np.testing.assert_array_equal(s["reps"], reps)
    # Rest lies between every two holds here: one continuous recording, no gap (a repetition
    # that follows another directly gets one: test_train_data.py).
    np.testing.assert_array_equal(s["seq"], np.arange(n, dtype=np.uint64))
    assert meta_units(s) == ("mV", "mV", "1")
    meta = s["metadata"]["session"]
    assert meta["subject"] == "3" and json.loads(meta["class_names"]) == NAMES
    assert meta["channels"] == "8" and "write_session" in meta["source"]
    label_events = [e for e in s["events"] if e["kind"] == "label"]
    assert label_events[0]["label"] == int(labels[0])
    assert {e["detail"] for e in label_events if e["label"] >= 0} <= set(NAMES)


def meta_units(s):
    m = s["metadata"]["session"]
    return m["units"], m["input_units"], m["scale_to_mv"]


def test_counts_need_their_size_and_whole_numbers_are_never_mv(tmp_path):
    counts = np.arange(-6, 6, dtype=np.int16).reshape(6, 2)
    p = tmp_path / "counts.mcap"
    emg_hand.write_session(p, counts, None, 200.0, units="counts", mv_per_count=0.5)
    s = emg_hand.read_session(str(p))
    np.testing.assert_array_equal(s["data"], counts.astype(np.float32) * 0.5)
    assert meta_units(s) == ("mV", "counts", "0.5")
    uv = tmp_path / "uv.mcap"
    emg_hand.write_session(uv, counts, None, 200.0, units="uV")
    np.testing.assert_allclose(emg_hand.read_session(str(uv))["data"], counts * 1e-3, rtol=1e-6)
    v = tmp_path / "v.mcap"
    emg_hand.write_session(v, np.full((4, 2), 0.002), None, 200.0, units="V")
    np.testing.assert_allclose(emg_hand.read_session(str(v))["data"], 2.0, rtol=1e-6)
    for kwargs, message in [
        (dict(), "every sample is a whole number, as ADC counts are, but the units are mV"),
        (dict(units="V"), "but the units are V"),
        (dict(units="counts"), "counts need the size of one count in mV"),
        (dict(units="counts", mv_per_count=-1.0), "positive number of mV, found -1"),
        (dict(units="mV", mv_per_count=2.0), "a scale (2) is for counts only"),
        (dict(units="mv"), "\"mv\" is not a unit samples are taken in"),
    ]:
        q = tmp_path / "refused.mcap"
        with pytest.raises(RunError) as e:
            emg_hand.write_session(q, counts, None, 200.0, **kwargs)
        assert message in str(e.value), (kwargs, str(e.value))
        assert not q.exists()


def test_float64_and_unlabelled_data(tmp_path):
    rng = np.random.default_rng(0)
    data = rng.normal(0, 0.1, size=(333, 4))  # float64, a partial last chunk
    p = tmp_path / "f64.mcap"
    w = emg_hand.write_session(p, data, None, 500.0, chunk_frames=100)
    assert (w["frames"], w["labelled"], w["chunks"]) == (333, 0, 4)
    s = emg_hand.read_session(str(p))
    np.testing.assert_array_equal(s["data"], data.astype(np.float32))
    assert (s["labels"] == -1).all() and (s["reps"] == -1).all() and s["sample_rate_hz"] == 500.0


def test_the_mcap_package_reads_it(tmp_path):
    from mcap.reader import make_reader

    data, labels, reps = simulated(reps=1, hold_s=0.2, rest_s=0.0)
    p = tmp_path / "m.mcap"
    emg_hand.write_session(p, data, labels, 2000.0, reps=reps, class_names=NAMES)
    with open(p, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics["/emg/raw"] == "emg_hand.RawChunk" and topics["/events"] == "emg_hand.Event"
        raw, events = [], []
        for _schema, channel, message in reader.iter_messages(topics=["/emg/raw", "/events"]):
            (raw if channel.topic == "/emg/raw" else events).append(json.loads(message.data))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert sum(m["frames"] for m in raw) == len(labels)
    assert all(m["channels"] == 8 and m["sample_rate_hz"] == 2000.0 for m in raw)
    got = np.concatenate([np.asarray(m["data"], dtype=np.float32).reshape(m["frames"], 8) for m in raw])
    np.testing.assert_array_equal(got, data)
    np.testing.assert_array_equal(np.concatenate([m["labels"] for m in raw]), labels)
    assert [e["kind"] for e in events].count("trial") == 1
    assert metadata["session"]["sample_rate_hz"] == "2000"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(data=np.zeros(10, np.float32)), "data: expected a 2-D array [frames, channels], found shape (10,)"),
        (dict(data=np.zeros((10, 2), np.int16)), "data: every sample is a whole number, as ADC counts are, but the units are mV"),
        (dict(data=np.zeros((10, 2), np.bool_)), "data: dtype bool is not a number type"),
        (dict(data=np.zeros((0, 2), np.float32), labels=np.zeros(0, np.int64)), "data: needs at least one frame and one channel"),
        (dict(labels=np.zeros(9, np.int64)), "labels: expected shape (10,), one value per frame of data, found (9,)"),
        (dict(labels=np.zeros(10, np.float32)), "labels: dtype float32 is not an integer type"),
        (dict(labels=np.full(10, 300)), "labels: frame 0: 300 is not -1 (none) or a valid class (0..=255)"),
        (dict(labels=np.full(10, -2)), "labels: frame 0: -2 is not -1 (none) or a valid class"),
        (dict(labels=np.full(10, 15), class_names=NAMES), "labels: frame 0: class 15 is out of range: there are 15 class names"),
        (dict(reps=np.zeros((10, 1), np.int64)), "reps: expected shape (10,)"),
        (dict(sample_rate_hz=0.0), "sample_rate_hz: must be a positive number"),
        (dict(sample_rate_hz=float("nan")), "sample_rate_hz: must be a positive number"),
        (dict(sample_rate_hz="2000"), "sample_rate_hz: expected a number"),
        (dict(compression="gzip"), "compression: \"gzip\" is not one of"),
        (dict(chunk_frames=0), "chunk_frames: must be in 1..="),
        (dict(data=np.full((10, 2), 1e39)), "data: frame 0, channel 0: 1e+39 does not fit float32"),
    ],
)
def test_bad_arguments_are_named_and_leave_no_file(tmp_path, kwargs, message):
    args = dict(data=np.zeros((10, 2), np.float32), labels=np.zeros(10, np.int64), sample_rate_hz=2000.0)
    args.update(kwargs)
    p = tmp_path / "bad.mcap"
    with pytest.raises(RunError) as e:
        emg_hand.write_session(p, args.pop("data"), args.pop("labels"), args.pop("sample_rate_hz"), **args)
    assert message in str(e.value)
    assert not p.exists()


def test_nan_and_inf_are_named_by_frame_and_channel(tmp_path):
    data = np.zeros((50, 3), np.float32)
    data[17, 2] = np.nan
    with pytest.raises(RunError, match=r"^data: frame 17, channel 2: NaN is not a finite number"):
        emg_hand.write_session(tmp_path / "nan.mcap", data, None, 2000.0)
    data[17, 2] = 0.0
    data[40, 1] = -np.inf
    with pytest.raises(RunError, match=r"^data: frame 40, channel 1: -inf is not a finite number"):
        emg_hand.write_session(tmp_path / "inf.mcap", data, None, 2000.0)
    assert not any(tmp_path.iterdir())


def test_unwritable_path_is_a_session_error(tmp_path):
    with pytest.raises(SessionError, match="no-such-dir"):
        emg_hand.write_session(tmp_path / "no-such-dir" / "s.mcap", np.zeros((4, 2), np.float32), None, 2000.0)


def test_a_damaged_session_reads_with_its_damage_reported_and_garbage_is_refused(tmp_path):
    data, labels, reps = simulated(reps=1, hold_s=0.3, rest_s=0.0)
    p = tmp_path / "d.mcap"
    emg_hand.write_session(p, data, labels, 2000.0, chunk_frames=20)
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF  # inside a compressed chunk: its CRC fails
    p.write_bytes(bytes(b))
    s = emg_hand.read_session(str(p))
    assert not s["complete"] and len(s["labels"]) < len(labels)
    g = tmp_path / "garbage.mcap"
    g.write_bytes(b"not an mcap file at all")
    with pytest.raises(SessionError, match="garbage.mcap: not an MCAP file"):
        emg_hand.read_session(str(g))


def daemon(*args, check=True):
    """The daemon binary (built by `cargo test`, or here)."""
    subprocess.run(["cargo", "build", "-q", "--locked", "-p", "daemon", "--bin", "daemon"], cwd=ROOT, check=True)
    exe = ROOT / "target" / "debug" / "daemon"
    r = subprocess.run([str(exe), *args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    if check and r.returncode != 0:
        raise AssertionError(f"daemon {' '.join(args)} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return r


def test_the_daemon_calibrates_and_replays_a_python_session(tmp_path):
    # A training subject's new session (as tests/pipeline.rs uses), at the paper's 100 ms hop.
    data, labels, reps = emg_hand.simulate(subject_seed=1, session_seed=11, reps=1, hold_s=2.0, rest_s=0.0)
    p = tmp_path / "py.mcap"
    emg_hand.write_session(p, data, labels, 2000.0, reps=reps, class_names=NAMES)
    r = daemon("calibrate", str(p), "--hop", "200", "--max-n", "9", "--precision", "f32")
    out = r.stdout
    assert "error %" in out and "changes in holds" in out and "holds never reached" in out, out
    rows = [m.groups() for m in re.finditer(r"^ +(\d+) +([\d.]+) +(\d+) +(\d+) +(\d+) / (\d+)", out, re.M)]
    assert [int(row[0]) for row in rows] == [1, 3, 5, 7, 9], out
    rec = re.search(r"^recommended: voter.fifo = (\d+) ", out, re.M)
    assert rec and int(rec.group(1)) % 2 == 1, out
    # The recommendation is one of the table's sizes, and no size has a lower voted error rate
    # unless one is stable (the paper's criterion comes first).
    errors = {int(n): float(e) for n, e, *_ in rows}
    assert int(rec.group(1)) in errors and ("stable" in out or errors[int(rec.group(1))] == min(errors.values())), out
    # A session written for training holds nothing classified live: replay says so and fails.
    r = daemon("replay", str(p), "--hop", "200", "--precision", "f32", check=False)
    assert r.returncode != 0 and "nothing to compare" in r.stderr, r.stdout + r.stderr
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("# mine\n[window]\nhop = 200\n")
    daemon("calibrate", str(p), "--config", str(cfg), "--max-n", "9", "--precision", "f32", "--write-config", str(cfg))
    text = cfg.read_text()
    assert text.startswith("# mine\n[window]\nhop = 200\n") and "[voter]" in text and "fifo = " in text, text


def test_a_python_session_plays_through_the_daemon_as_its_source(tmp_path):
    # A training subject's new session, four holds of about 2 s: paced in real time, then the
    # end of the file ends the daemon (rc 0, hand safe). No timing is asserted.
    data, labels, reps = emg_hand.simulate(subject_seed=1, session_seed=11, reps=1, hold_s=2.0, rest_s=0.0)
    keep = np.isin(labels, [0, 3, 7, 12])  # four gestures, about 8 s
    p = tmp_path / "play.mcap"
    emg_hand.write_session(p, data[keep], labels[keep], 2000.0, class_names=NAMES)
    cfg = tmp_path / "play.toml"
    cfg.write_text(f'[source]\nkind = "file"\n[source.file]\npath = "{p}"\n[window]\nhop = 200\n[model]\nthreads = 1\n')
    r = daemon("--config", str(cfg), "--quiet", "--instance", f"pyfile_{os.getpid()}")
    m = re.search(r"stopped: (\d+) windows, accuracy ([\d.]+) % \(voted ([\d.]+) %\)", r.stdout)
    assert m, r.stdout + r.stderr
    windows, acc, voted = int(m.group(1)), float(m.group(2)), float(m.group(3))
    print(f"daemon played {keep.sum() / 2000:.1f} s: {windows} windows, accuracy {acc} % (voted {voted} %)")
    assert windows >= 20, r.stdout  # 80 windows in the file; a loaded machine may drop some
    assert voted >= 50.0, r.stdout  # chance is 6.7 %; measured about 80 %
    assert "hand left in its safe state" in r.stdout, r.stdout
