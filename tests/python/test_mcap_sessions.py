"""Sessions recorded by emg-io are read by the `mcap` Python package, the reader other tools use."""
import json
import pathlib
import subprocess

import pytest
from mcap.reader import NonSeekingReader, make_reader

ROOT = pathlib.Path(__file__).resolve().parents[2]
RECORD_SIM = ROOT / "target" / "debug" / "examples" / "record_sim"


@pytest.fixture(scope="module")
def recorder():
    if not RECORD_SIM.exists():
        pytest.fail(f"{RECORD_SIM} is missing: run `cargo test --workspace` (it builds the examples) first")
    return RECORD_SIM


def test_simulated_session_reads_back_in_python(recorder, tmp_path):
    out = tmp_path / "session.mcap"
    subprocess.run([str(recorder), str(out), "--seconds", "3"], check=True)
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: reader.get_summary().schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics["/emg/raw"] == "emg_hand.RawChunk"
        assert set(topics) == {"/emg/raw", "/cnn/prediction", "/vote", "/fingers/command", "/fingers/position", "/events"}
        counts = {}
        frames = 0
        labels = set()
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/emg/raw":
                m = json.loads(message.data)
                assert len(m["data"]) == m["frames"] * m["channels"] == m["frames"] * 8
                assert message.log_time == m["timestamp_ns"]
                frames += m["frames"]
                labels.update(m["labels"])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts["/emg/raw"] == 3 * 2000 // 20
    assert counts["/events"] == 15  # one label event per gesture
    assert frames == 6000
    assert labels == set(range(15))
    assert meta["session"]["sample_rate_hz"] == "2000"


def test_killed_recorder_is_recovered_by_the_non_seeking_reader(recorder, tmp_path):
    out = tmp_path / "killed.mcap"
    subprocess.run([str(recorder), str(out), "--seconds", "4", "--killed"], check=True)
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    frames = 0
    with open(cut, "rb") as f:
        try:
            # log_time_order=False: the sorting reader buffers everything and loses it all at
            # the torn end; the streaming order yields every message of the complete chunks.
            for record in NonSeekingReader(f).iter_messages(log_time_order=False):
                _, channel, message = record
                if channel.topic == "/emg/raw":
                    frames += json.loads(message.data)["frames"]
        except Exception:
            pass  # the reader stops at the torn chunk, as expected
    assert 0 < frames < 8000
