"""The default model's training recipe: session augmentation, the lr schedule, extra sittings,
new-session scoring and the classical baselines the model card compares against."""
import json
import math
import pathlib

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from emg_hand import Model, simulate  # noqa: E402
from emg_hand import RunError, classical  # noqa: E402
from emg_hand.augment import SessionAugment  # noqa: E402
from emg_hand.training.loop import TrainConfig, lr_at  # noqa: E402
from emg_hand.train import main  # noqa: E402
from emg_hand.training.windows import windows_of  # noqa: E402
import emg_hand  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[3]
SHIPPED = ROOT / "models" / "table1-sim.safetensors"


def _windows(subject, session, hold_s=2.0, reps=2, hop=100):
    data, labels, r = simulate(subject_seed=subject, session_seed=session, reps=reps, hold_s=hold_s, rest_s=0.5)
    return windows_of(data, labels.astype(np.int64), r >= 0, 200, hop, subject)


# ---------------------------------------------------------------- augmentation


def _off(**on):
    base = dict(rotation_sd=0.0, channel_gain_sd=0.0, global_gain_sd=0.0, noise_mv=0.0, mains_mv=0.0, p=1.0)
    base.update(on)
    return SessionAugment(**base)


def test_augment_with_every_knob_off_or_p_zero_is_the_identity():
    x = torch.randn(16, 200, 8) * 0.1
    g = torch.Generator().manual_seed(0)
    assert torch.equal(_off()(x, g), x)
    assert torch.equal(SessionAugment(p=0.0)(x, g), x)


def test_rotation_moves_an_electrodes_signal_onto_two_neighbours_round_the_forearm():
    # Only electrode 3 active: a rotation by k + f spacings puts 1 - f of it on one electrode and
    # f on its neighbour (electrode 7 neighbours electrode 0), and loses nothing.
    b, c = 256, 8
    x = torch.zeros(b, 4, c)
    x[:, :, 3] = 1.0
    y = _off(rotation_sd=0.7)(x, torch.Generator().manual_seed(1))
    row = y[:, 0, :]
    assert torch.allclose(row.sum(dim=1), torch.ones(b), atol=1e-5)
    assert (row >= -1e-6).all()
    moved = 0
    for w in range(b):
        on = [k for k in range(c) if row[w, k] > 1e-6]
        assert 1 <= len(on) <= 2, f"window {w}: signal spread over {on}"
        if len(on) == 2:
            assert (on[1] - on[0]) % c in (1, c - 1), f"window {w}: {on} are not neighbours"
        moved += on != [3]
    assert moved > b // 2, "a rotation of 0.7 spacings RMS moves most windows"


def test_gain_scales_each_channel_by_one_factor_and_mains_stays_within_its_amplitude():
    x = torch.randn(32, 200, 8) * 0.2 + 0.5
    y = _off(channel_gain_sd=0.2, global_gain_sd=0.1)(x, torch.Generator().manual_seed(2))
    ratio = y / x
    assert torch.allclose(ratio, ratio[:, :1, :].expand_as(ratio), rtol=1e-5)
    assert 0.4 < float(ratio.min()) and float(ratio.max()) < 2.5
    z = torch.zeros(32, 200, 8)
    m = _off(mains_mv=0.03)(z, torch.Generator().manual_seed(3))
    assert float(m.abs().max()) <= 0.03 + 1e-6 and float(m.abs().max()) > 0.01
    # 50 or 60 Hz: 200 samples at 2 kHz are 5 or 6 whole periods, so each channel sums to ~0.
    assert float(m.sum(dim=1).abs().max()) < 1e-3


# ---------------------------------------------------------------- schedule


def test_cosine_schedule_warms_up_then_decays_to_a_hundredth():
    cfg = TrainConfig(lr=1e-3, schedule="cosine", warmup=0.1)
    ps = np.linspace(0, 1, 1001)
    lrs = [lr_at(cfg, p) for p in ps]
    assert math.isclose(lrs[0], 1e-4)
    assert math.isclose(max(lrs), 1e-3, rel_tol=1e-3) and int(np.argmax(lrs)) == 100
    assert all(a >= b for a, b in zip(lrs[100:], lrs[101:])), "after the warm-up the lr only falls"
    assert math.isclose(lrs[-1], 1e-5) and lr_at(cfg, 7.0) == lrs[-1], "past the end it stays at the floor"
    assert lr_at(TrainConfig(lr=3e-4), 0.99) == 3e-4
    with pytest.raises(emg_hand.RunError, match="schedule"):
        lr_at(TrainConfig(schedule="step"), 0.0)


def test_a_cpu_budget_ends_the_run_and_its_schedule(tmp_path):
    # A budget far below one epoch's CPU time: the run stops inside its first epoch, and says so.
    rc = main(["--out", str(tmp_path / "m.safetensors"), "--out-dir", str(tmp_path), "--epochs", "50", "--windows-per-epoch", "100000",
               "--batch", "32", "--schedule", "cosine", "--cpu-minutes", "0.05", "--train-subjects", "1", "--test-subjects", "101",
               "--hold-s", "1", "--new-session-seed", "0", "--val-windows", "16", "--no-final-eval"])
    assert rc == 0
    h = json.load(open(tmp_path / "report.json"))["history"]
    assert len(h) == 2 and 0 < h[1]["windows"] < 100000
    assert h[1]["cpu_minutes"] < 1.0


def test_a_budget_spent_before_an_epoch_begins_records_no_empty_epoch(tmp_path):
    # Spent before the first step: the history holds the starting scores only, no epoch of 0
    # windows at accuracy 0, and no checkpoint claims an epoch that never ran; the file is written.
    rc = main(["--out", str(tmp_path / "m.safetensors"), "--out-dir", str(tmp_path), "--epochs", "3", "--windows-per-epoch", "64",
               "--batch", "32", "--cpu-minutes", "1e-9", "--train-subjects", "1", "--test-subjects", "101",
               "--hold-s", "1", "--new-session-seed", "0", "--val-windows", "16", "--no-final-eval"])
    assert rc == 0
    h = json.load(open(tmp_path / "report.json"))["history"]
    assert len(h) == 1 and h[0]["loss"] is None, h
    assert not (tmp_path / "checkpoint.pt").exists()
    assert (tmp_path / "m.safetensors").exists()


# ---------------------------------------------------------------- classical baselines


def test_hudgins_features_count_crossings_and_slope_changes_of_a_known_signal():
    t = np.arange(200) / 2000.0
    x = np.stack([0.5 * np.sin(2 * np.pi * 50 * t + np.pi / 4)] * 2, axis=1)[None]  # 5 periods
    x[0, :, 1] = 0.001 * np.sin(2 * np.pi * 50 * t + np.pi / 4)  # below the noise threshold
    f = classical.hudgins_td(x)
    mav, wl, zc, ssc = f[0, 0:2], f[0, 2:4], f[0, 4:6], f[0, 6:8]
    assert math.isclose(mav[0], 0.5 * 2 / np.pi, rel_tol=0.02)
    assert math.isclose(wl[0], 0.5 * 4 * 5, rel_tol=0.02)
    assert zc[0] == 10 and ssc[0] == 10
    assert zc[1] == 0 and ssc[1] == 0, "crossings below the threshold are noise, not counted"
    assert classical.log_td_cov(x).shape == (1, 5 * 2 + 1)


def test_a_per_person_lda_holds_up_on_that_persons_next_session():
    # What the model card's classical column relies on: fitted on one sitting of subject 3, scored
    # on a later sitting of the same person and on another person.
    tr, nxt, other = _windows(3, 3), _windows(3, 1003), _windows(4, 4)
    m = classical.Lda().fit(classical.features_of(tr, "log_td_cov"), tr.labels, 15)
    acc = lambda w: float((m.predict(classical.features_of(w, "log_td_cov")) == w.labels).mean())  # noqa: E731
    a_next, a_other = acc(nxt), acc(other)
    print(f"per-person LDA: next session {a_next:.3f}, another person {a_other:.3f}")
    assert a_next > 0.7 and a_other < a_next - 0.3
    q = classical.Qda().fit(classical.features_of(tr, "log_td_cov"), tr.labels, 15)
    assert float((q.predict(classical.features_of(tr, "log_td_cov")) == tr.labels).mean()) > 0.9


def test_classical_models_refuse_bad_settings():
    with pytest.raises(RunError, match="shrinkage"):
        classical.Lda(shrinkage=1.5)
    with pytest.raises(RunError, match="unknown feature set 'fft'"):
        classical.features_of(_windows(1, 1, hold_s=0.5, reps=1), "fft")


# ---------------------------------------------------------------- the CLI


def test_recipe_cli_reports_new_session_baselines_and_cpu_curve(tmp_path):
    out = tmp_path / "m.safetensors"
    rc = main([
        "--out", str(out), "--out-dir", str(tmp_path), "--epochs", "2", "--windows-per-epoch", "192", "--batch", "64",
        "--lr", "1e-3", "--schedule", "cosine", "--label-smoothing", "0.1", "--augment", "--threads", "2",
        "--train-subjects", "1", "2", "--test-subjects", "101", "--hold-s", "1", "--sessions-per-subject", "2",
        "--session-hold-s", "1", "--new-session-hold-s", "1", "--eval-hop", "200", "--val-windows", "64", "--baselines",
    ])
    assert rc == 0
    rep = json.load(open(tmp_path / "report.json"))
    assert set(rep) >= {"val", "new_session", "test", "baselines", "history"}
    h = rep["history"]
    # The starting point, then one record per epoch.
    assert len(h) == 3 and h[0]["loss"] is None and h[0]["cpu_minutes"] == 0.0
    assert 0 < h[1]["cpu_minutes"] < h[2]["cpu_minutes"] and h[1]["loss"] > 0
    assert h[2]["lr"] < h[1]["lr"], "the cosine schedule decays over the run"
    assert all(0.0 <= r["new_session_accuracy"] <= 1.0 for r in h)
    # Sittings of the training subjects that the run never saw, scored by the engine.
    assert rep["new_session"]["windows"] > 0 and rep["data"]["new_session_seed"] == 1000
    b = rep["baselines"]
    assert set(b) == {"pooled LDA, Hudgins TD", "pooled LDA, log-TD + covariance", "pooled QDA, log-TD + covariance", "per-subject LDA, log-TD + covariance"}
    for scores in b.values():
        assert all(0.0 <= v <= 1.0 for v in scores.values())
    assert set(b["pooled LDA, Hudgins TD"]) == {"val", "new_session", "test"}
    # No per-subject model for a subject the training never saw.
    assert set(b["per-subject LDA, log-TD + covariance"]) == {"val", "new_session"}
    assert Model.load(str(out)).input_shape == (200, 8)


def test_training_resumes_from_the_shipped_f16_file_without_optimiser_state(tmp_path):
    # --epochs 0 exports the starting point: the shipped f16 weights round-trip through PyTorch
    # unchanged, so a run can continue from the file alone.
    out = tmp_path / "same.safetensors"
    rc = main(["--finetune", str(SHIPPED), "--out", str(out), "--out-dir", str(tmp_path), "--epochs", "0",
               "--train-subjects", "1", "--test-subjects", "101", "--hold-s", "0.5", "--new-session-seed", "0", "--eval-hop", "400"])
    assert rc == 0
    a, b = Model.load(str(SHIPPED)), Model.load(str(out))
    for name in ("layers.0.weight", "layers.1.weight", "layers.8.weight", "layers.10.bias"):
        assert np.array_equal(a.tensor(name), b.tensor(name)), name


def test_cli_refuses_nonsense_settings(tmp_path, capsys):
    for bad, what in ((["--sessions-per-subject", "0"], "--sessions-per-subject"), (["--lr", "-1"], "--lr"),
                      (["--label-smoothing", "1.5"], "--label-smoothing"), (["--warmup", "2"], "--warmup"),
                      (["--augment", "--augment-p", "1.5"], "--augment-p"), (["--augment", "--augment-p", "nan"], "--augment-p"),
                      (["--augment-p", "0.5"], "needs --augment")):
        with pytest.raises(SystemExit):
            main(["--out", str(tmp_path / "x.safetensors")] + bad)
        assert what in capsys.readouterr().err


def test_freeze_keeps_the_first_layers_bit_identical_and_trains_the_rest(tmp_path):
    # A fine-tune with --freeze 3 moves only the layers after the third weight layer: the first
    # three come out of the exported file exactly as they went in.
    out = tmp_path / "frozen.safetensors"
    rc = main(["--finetune", str(SHIPPED), "--freeze", "3", "--out", str(out), "--out-dir", str(tmp_path),
               "--epochs", "1", "--windows-per-epoch", "64", "--batch", "32", "--lr", "1e-3", "--no-final-eval",
               "--val-windows", "32", "--train-subjects", "1", "--test-subjects", "101", "--hold-s", "0.5",
               "--new-session-seed", "0", "--eval-hop", "400"])
    assert rc == 0
    a, b = Model.load(str(SHIPPED)), Model.load(str(out))
    weighted = [f"layers.{i}" for i, layer in enumerate(a.spec["layers"]) if layer["type"] in ("conv1d", "dense")]
    assert len(weighted) > 3
    for name in weighted[:3]:
        for part in ("weight", "bias"):
            assert np.array_equal(a.tensor(f"{name}.{part}"), b.tensor(f"{name}.{part}")), f"{name}.{part} moved while frozen"
    moved = [n for n in weighted[3:] if not np.array_equal(a.tensor(f"{n}.weight"), b.tensor(f"{n}.weight"))]
    assert moved == weighted[3:], f"only {moved} of the trained layers {weighted[3:]} moved"


def test_augment_p_zero_trains_every_window_as_recorded(tmp_path):
    # --augment --augment-p 0 must train exactly as no augmentation at all (the same seed, the same
    # windows, the same weights bit for bit); with the default share (0.8) the weights would differ.
    common = ["--finetune", str(SHIPPED), "--dtype", "f32", "--epochs", "1", "--windows-per-epoch", "64", "--batch", "32",
              "--lr", "1e-3", "--dropout", "0", "--threads", "1", "--no-final-eval", "--val-windows", "8", "--train-subjects", "1",
              "--test-subjects", "101", "--hold-s", "0.5", "--new-session-seed", "0", "--eval-hop", "400", "--input-scale", "10"]
    files = {}
    for tag, extra in (("plain", []), ("p0", ["--augment", "--augment-p", "0"]), ("p1", ["--augment", "--augment-p", "1"])):
        out = tmp_path / f"{tag}.safetensors"
        assert main(common + ["--out", str(out), "--out-dir", str(tmp_path / tag)] + extra) == 0
        files[tag] = Model.load(str(out))
    names = [f"layers.{i}.weight" for i, layer in enumerate(files["plain"].spec["layers"]) if layer["type"] in ("conv1d", "dense")]
    assert all(np.array_equal(files["plain"].tensor(n), files["p0"].tensor(n)) for n in names)
    assert any(not np.array_equal(files["plain"].tensor(n), files["p1"].tensor(n)) for n in names), "--augment-p 1 trained as recorded"
    assert json.load(open(tmp_path / "p0" / "report.json"))["train"]["augment_p"] == 0.0


def test_cli_refuses_freeze_without_a_file_or_past_the_last_layer(tmp_path, capsys):
    for bad, what in ((["--freeze", "2"], "needs --finetune"),
                      (["--finetune", str(SHIPPED), "--freeze", "99"], "weight layers"),
                      (["--finetune", str(SHIPPED), "--freeze", "-1"], "--freeze")):
        with pytest.raises(SystemExit):
            main(["--out", str(tmp_path / "x.safetensors"), "--epochs", "0"] + bad)
        assert what in capsys.readouterr().err
    assert not (tmp_path / "x.safetensors").exists()


# ---------------------------------------------------------------- weight average


def test_the_weight_average_follows_the_trained_weights_and_swaps_back():
    from emg_hand.training.loop import WeightAverage

    net = torch.nn.Linear(3, 2)
    with torch.no_grad():
        net.weight.fill_(1.0)
        net.bias.fill_(0.0)
    avg = WeightAverage(net, 0.75)
    with torch.no_grad():
        net.weight.fill_(5.0)
        net.bias.fill_(4.0)
    avg.update()
    # 0.75 of where it was, 0.25 of the trained weights.
    assert torch.allclose(avg.avg[0], torch.full((2, 3), 2.0)) and torch.allclose(avg.avg[1], torch.full((2,), 1.0))
    with avg.swapped_in():
        assert torch.allclose(net.weight, torch.full((2, 3), 2.0))
    assert torch.equal(net.weight, torch.full((2, 3), 5.0)), "the trained weights come back after scoring"
    with pytest.raises(emg_hand.RunError, match="decay"):
        WeightAverage(net, 1.0)
    with pytest.raises(emg_hand.ModelError, match="does not match"):
        avg.load([torch.zeros(3)])


def test_with_ema_the_run_exports_the_average_and_checkpoints_both(tmp_path):
    from emg_hand.training.net import SpecNet

    out = tmp_path / "avg.safetensors"
    rc = main(["--finetune", str(SHIPPED), "--out", str(out), "--out-dir", str(tmp_path), "--dtype", "f32", "--ema", "0.5", "--input-scale", "10",
               "--epochs", "1", "--windows-per-epoch", "64", "--batch", "32", "--lr", "1e-3", "--no-final-eval",
               "--val-windows", "32", "--train-subjects", "1", "--test-subjects", "101", "--hold-s", "0.5",
               "--new-session-seed", "0", "--eval-hop", "400"])
    assert rc == 0
    ckpt = torch.load(tmp_path / "checkpoint.pt", map_location="cpu", weights_only=False)
    exported = Model.load(str(out))
    trained, average = (SpecNet(ckpt["spec"], dropout=0.1, input_scale=10.0) for _ in range(2))
    trained.load_state_dict(ckpt["model"])
    with torch.no_grad():
        for q, a in zip(average.parameters(), ckpt["ema"]):
            q.copy_(a)
    t, a = trained.to_engine(), average.to_engine()
    names = [f"layers.{i}.{part}" for i, l in enumerate(exported.spec["layers"]) if l["type"] in ("conv1d", "dense") for part in ("weight", "bias")]
    for name in names:
        assert np.array_equal(exported.tensor(name), a.tensor(name)), f"{name}: the export is not the average"
    assert any(not np.array_equal(exported.tensor(n), t.tensor(n)) for n in names), "the average equals the trained weights after two steps at lr 1e-3"
    rec = json.load(open(tmp_path / "report.json"))["history"][-1]
    assert "trained_val_accuracy" in rec and "val_accuracy" in rec


def test_cli_refuses_an_ema_decay_outside_zero_to_one(tmp_path, capsys):
    for bad in ("1", "-0.5", "1.5"):
        with pytest.raises(SystemExit):
            main(["--out", str(tmp_path / "x.safetensors"), "--ema", bad])
        assert "--ema" in capsys.readouterr().err
