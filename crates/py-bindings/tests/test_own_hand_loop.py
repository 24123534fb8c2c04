"""The README's "Fit it to your own hand" loop, end to end on the simulator: a prompted recording
of a held-out simulated person (`daemon collect`) -> fine-tuning on it (`emg-hand-train`) ->
`daemon control reload` of a running daemon -> its accuracy on a later session of that person
is higher after the reload than before."""
import os
import pathlib
import re
import shutil
import subprocess
import time

import pytest

torch = pytest.importorskip("torch")

from emg_hand.train import main  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[3]
DAEMON = ROOT / "target" / "debug" / "daemon"
SHIPPED = ROOT / "models" / "table1-sim.safetensors"
PERSON = 101  # a simulated subject the shipped model never saw


def daemon(*args, **kw):
    return subprocess.run([str(DAEMON), *map(str, args)], capture_output=True, text=True, timeout=600, **kw)


def test_collect_finetune_reload_raises_a_new_persons_accuracy(tmp_path):
    if not DAEMON.exists():
        pytest.fail(f"{DAEMON} is missing: run `cargo test --workspace` (it builds the daemon) first")
    # 1. The prompted recording (the simulated person performs the prompts), 15 gestures x 2.
    rec_cfg = tmp_path / "collect.toml"
    rec_cfg.write_text(f"[source]\nsubject_seed = {PERSON}\nsession_seed = 5\nrealtime = false\n")
    session = tmp_path / "me.mcap"
    r = daemon("collect", "--config", rec_cfg, "--out", session, "--reps", "2", "--hold", "3", "--rest", "0.5", "--ready", "0.5", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "labels agree with what the simulated subject did on 100.00 %" in r.stdout, r.stdout

    # 2. Fine-tuning the shipped model on it.
    mine = tmp_path / "mine.safetensors"
    rc = main([
        "--finetune", str(SHIPPED), "--session", str(session), "--out", str(mine), "--out-dir", str(tmp_path),
        "--epochs", "2", "--windows-per-epoch", "1000", "--batch", "32", "--lr", "1e-4", "--dropout", "0.3",
        "--val-windows", "200", "--threads", "2",
    ])
    assert rc == 0

    # 3. A daemon on a later session of that person, running the shipped model; the fine-tuned
    # file is put in its place and the daemon told to reload.
    live = tmp_path / "live.safetensors"
    shutil.copy(SHIPPED, live)
    instance = f"ownhand{os.getpid()}"
    cfg = tmp_path / "daemon.toml"
    cfg.write_text(
        f'[model]\npath = "{live}"\n[window]\nhop = 200\n[ipc]\ninstance = "{instance}"\ncontrol = true\n'
        f"[source]\nsubject_seed = {PERSON}\nsession_seed = 9\nhold_s = [1.5, 2.5]\n"
    )
    p = subprocess.Popen([str(DAEMON), "--config", str(cfg), "--quiet", "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        before = None
        for line in p.stdout:
            lines.append(line)
            m = re.match(r"t=(\d+)s windows=(\d+) acc=([\d.]+)%", line)
            if m and before is None and int(m.group(1)) >= 28:
                before = (int(m.group(2)), float(m.group(3)))
                tmp = tmp_path / "incoming.safetensors"
                shutil.copy(mine, tmp)
                os.replace(tmp, live)  # the whole file at once, never half written
                r = daemon("control", "reload", "--instance", instance)
                assert r.returncode == 0, r.stderr
            if line.startswith("stopped:"):
                break
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    out = "".join(lines)
    assert p.returncode == 0, out + p.stderr.read()
    assert before is not None, out
    assert "model reloads 1 (refused 0)" in out, out
    m = re.search(r"stopped: (\d+) windows, accuracy ([\d.]+) %", out)
    n_end, acc_end = int(m.group(1)), float(m.group(2))
    n0, acc0 = before
    after = (acc_end * n_end - acc0 * n0) / (n_end - n0)
    print(f"held-out person {PERSON}, later session: window accuracy {acc0:.1f} % over {n0} windows before the reload, {after:.1f} % over {n_end - n0} after")
    # Measured: 36.3 % before (281 windows), 62.1 % after (319). A margin of 8 points is far
    # outside the spread of 300 windows (about 3 points).
    assert n0 >= 150 and n_end - n0 >= 150, out
    assert after >= acc0 + 8.0, f"before {acc0:.1f} %, after {after:.1f} %"
