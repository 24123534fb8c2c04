"""Fine-tuning the shipped model on a recorded MCAP session, through the training CLI."""
import json
import pathlib
import subprocess

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from emg_hand import Model  # noqa: E402
from emg_hand.train import main  # noqa: E402
from emg_hand.training.sessions import segments, session_splits, session_windows  # noqa: E402
import emg_hand  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[3]
RECORD_SIM = ROOT / "target" / "debug" / "examples" / "record_sim"
SHIPPED = ROOT / "models" / "table1-sim.safetensors"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    if not RECORD_SIM.exists():
        pytest.fail(f"{RECORD_SIM} is missing: run `cargo test --workspace` (it builds the examples) first")
    out = tmp_path_factory.mktemp("ft") / "subject101.mcap"
    # A new (held-out) simulated subject: 15 gestures x 3 holds of 1 s.
    subprocess.run([str(RECORD_SIM), str(out), "--seconds", "15", "--reps", "3", "--subject", "101", "--session", "5"], check=True)
    return out


def test_session_split_is_by_hold_and_never_overlaps(session):
    w = session_windows(str(session), 200, 20)
    assert set(np.unique(w.labels)) == set(range(15))
    sp = session_splits(w)
    assert len(sp["train"]) + len(sp["val"]) == len(w)
    # Every gesture's third hold validates: each class is in both splits.
    assert set(np.unique(sp["val"].labels)) == set(range(15))
    # No validation window shares a frame with a training window.
    tr = np.zeros(len(w.data), dtype=bool)
    for st in sp["train"].starts:
        tr[st : st + 200] = True
    for st in sp["val"].starts:
        assert not tr[st : st + 200].any(), f"validation window at {st} overlaps training data"
    # Segments are runs of one label.
    seg = segments(w)
    for sid in np.unique(seg):
        assert len(np.unique(w.labels[seg == sid])) == 1


def test_finetune_cli_writes_a_loadable_model_and_reports_before_and_after(session, tmp_path, capsys):
    out = tmp_path / "mine.safetensors"
    # The same person's next sitting (a session trained on cannot be its own later one).
    later = tmp_path / "subject101-later.mcap"
    subprocess.run([str(RECORD_SIM), str(later), "--seconds", "5", "--reps", "1", "--subject", "101", "--session", "6"], check=True)
    rc = main([
        "--finetune", str(SHIPPED), "--session", str(session), "--eval-session", str(later),
        "--out", str(out), "--out-dir", str(tmp_path), "--epochs", "1", "--windows-per-epoch", "128",
        "--batch", "32", "--lr", "1e-4", "--val-windows", "64", "--threads", "2", "--dropout", "0.3", "--baselines",
    ])
    assert rc == 0
    rep = json.load(open(tmp_path / "report.json"))
    # The person's own classical models, fitted on the same training holds, scored on the same
    # held-out holds as the fine-tuned network.
    assert set(rep["baselines"]) == {"LDA, Hudgins TD", "LDA, log-TD + covariance", "QDA, log-TD + covariance"}
    assert all(set(v) == {"val", "new_session"} and all(0 <= a <= 1 for a in v.values()) for v in rep["baselines"].values())
    assert rep["data"]["sessions"] == [str(session)]
    # The later session is the person's new session: scored before, after, and on every epoch.
    assert set(rep["before"]) == {"val", "new_session"} and set(rep) >= {"val", "new_session", "history"}
    first = rep["history"][1]  # [0] is the starting point, scored before any step
    assert rep["history"][0]["loss"] is None and first["loss"] > 0 and np.isfinite(first["loss"])
    assert all(0 <= h["new_session_accuracy"] <= 1 for h in rep["history"])
    m = Model.load(str(out))
    start = Model.load(str(SHIPPED))
    # The weights moved, and the model still gives distributions.
    assert not np.array_equal(m.tensor("layers.0.weight"), start.tensor("layers.0.weight"))
    x, _ = session_windows(str(session), 200, 200).batch(np.arange(4))
    p = m.predict(x.numpy())
    assert p.shape == (4, 15) and np.allclose(p.sum(axis=1), 1.0, atol=1e-5)


def test_a_session_without_labels_is_refused_by_name(tmp_path, monkeypatch):
    # What a recording without a prompted schedule looks like: no true gesture on any frame.
    import emg_hand.training.sessions as t

    path = tmp_path / "unlabelled.mcap"
    subprocess.run([str(RECORD_SIM), str(path), "--seconds", "1"], check=True)
    real = t.read_session

    def blank(p):
        s = real(p)
        s["labels"] = np.full_like(s["labels"], -1)
        return s

    monkeypatch.setattr(t, "read_session", blank)
    with pytest.raises(emg_hand.SessionError, match="unlabelled.mcap: no labelled frames"):
        t.session_windows(str(path), 200, 20)
