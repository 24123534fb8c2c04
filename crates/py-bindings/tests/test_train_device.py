"""The GPU training path: the bundle a machine without Rust installs, and the device and
wall-clock budget of the loop (run here on the CPU, at a tiny size)."""
import json
import os
import pathlib
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")

from emg_hand import Model, simulate  # noqa: E402
from emg_hand.train import main  # noqa: E402
from emg_hand.training.loop import TrainConfig, train, training_device  # noqa: E402
from emg_hand.training.net import SpecNet  # noqa: E402
from emg_hand.training.windows import windows_of  # noqa: E402
import emg_hand  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[3]
SCRIPT = ROOT / "models" / "train_device.sh"


def test_the_device_bundle_trains_from_its_own_wheel_with_no_checkout_python(tmp_path):
    bundle, out = tmp_path / "bundle", tmp_path / "out"
    venv_bin = pathlib.Path(sys.executable).parent
    env = dict(os.environ, MATURIN=str(venv_bin / "maturin"), PATH=f"{venv_bin}:{os.environ['PATH']}")
    env.pop("PYTHONPATH", None)
    subprocess.run(["bash", str(SCRIPT), "prepare", "--dev", str(bundle)], cwd=ROOT, env=env, check=True)
    wheels = list(bundle.glob("emg_hand-*-abi3-*.whl"))
    assert len(wheels) == 1, sorted(p.name for p in bundle.iterdir())
    assert (bundle / "recipe.args").read_text().startswith("--finetune models/table1-sim.safetensors")
    run = subprocess.run(["bash", str(SCRIPT), "train", str(bundle), str(out), "--tiny", "--device", "cpu", "--minutes", "2"],
                         cwd=ROOT, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    first = json.loads((out / "train.log").read_text().splitlines()[0])
    # The package came from the wheel, installed apart, not from this checkout or the test venv.
    assert first["emg_hand"].startswith("/tmp/emg-site."), first
    report = json.loads((out / "report.json").read_text())
    assert report["train"]["device"] == "cpu" and report["train"]["wall_minutes"] == 2.0
    assert report["history"][-1]["windows"] == 64
    m = Model.load(str(out / "table1.safetensors"))
    assert m.spec["input"] == {"time": 200, "channels": 8}
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["device"] == "cpu" and 0.0 <= summary["val"] <= 1.0


def test_train_without_a_bundle_says_to_prepare_one(tmp_path):
    run = subprocess.run(["bash", str(SCRIPT), "train", str(tmp_path), str(tmp_path / "out")], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 2 and "holds no emg_hand abi3 wheel" in run.stderr and "prepare" in run.stderr


def test_a_device_this_pytorch_cannot_train_on_is_refused_by_name(tmp_path, capsys):
    with pytest.raises(emg_hand.RunError, match="'tpu'"):
        training_device("tpu")
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: the refusal of a missing GPU is not reachable")
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "m.safetensors"), "--device", "cuda", "--epochs", "0"])
    assert "'cuda', but this PyTorch" in capsys.readouterr().err


def test_a_wall_clock_budget_stops_the_run_and_is_named(tmp_path):
    data, labels, reps = simulate(subject_seed=1, session_seed=1, reps=1, hold_s=0.5)
    w = windows_of(data, labels.astype("int64"), reps >= 0, 200, 20)
    spec = Model.load(str(ROOT / "models" / "table1-sim.safetensors")).spec
    net = SpecNet(spec)
    logged = []
    cfg = TrainConfig(epochs=3, windows_per_epoch=len(w), batch=16, bf16=False, threads=1, out_dir=str(tmp_path), wall_minutes=1e-9)
    history = train(net, {"train": w, "val": w.subset([])}, cfg, log=lambda s, **_: logged.append(s))
    assert history == [] and any("wall-clock budget of 1e-09 min spent before epoch 1" in s for s in logged), logged
