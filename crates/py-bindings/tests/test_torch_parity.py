"""PyTorch forward vs the Rust engine on the same weights: max abs probability difference
<= 1e-5, for a small odd-length network and for Table I; and the engine -> PyTorch loader."""
import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="PyTorch is installed by scripts/test.sh; this skip only applies outside it")

from emg_hand import Model, export, table1_spec  # noqa: E402
from emg_hand.training.net import SpecNet  # noqa: E402

from test_bindings import SMALL  # noqa: E402


def parity(spec, seed, n):
    torch.manual_seed(seed)
    net = SpecNet(spec).eval()
    # Larger-than-default biases so that every ReLU regime is exercised.
    with torch.no_grad():
        for b in net.blocks:
            b.bias.uniform_(-0.3, 0.3)
    engine = net.to_engine()
    t, c = spec["input"]["time"], spec["input"]["channels"]
    x = np.random.default_rng(seed).uniform(-1, 1, (n, t, c)).astype(np.float32)
    with torch.no_grad():
        want = torch.softmax(net(torch.from_numpy(x)).double(), -1).numpy()
    got = engine.predict(x)
    return np.abs(got - want).max(), net, engine, x


def test_small_network_parity():
    diff, *_ = parity(SMALL, 0, 16)
    assert diff <= 1e-5


def test_table1_parity():
    diff, *_ = parity(table1_spec(), 1, 4)
    assert diff <= 1e-5


def test_state_dict_export_helper_matches_to_engine():
    _, net, engine, x = parity(SMALL, 2, 3)
    arrays = export.from_torch_state_dict(SMALL, net.state_dict())
    np.testing.assert_array_equal(Model.from_arrays(SMALL, arrays).predict(x), engine.predict(x))


def test_engine_weights_load_back_into_pytorch():
    _, net, engine, x = parity(SMALL, 3, 3)
    other = SpecNet(SMALL).eval()
    other.load_engine(engine)
    with torch.no_grad():
        a = net(torch.from_numpy(x))
        b = other(torch.from_numpy(x))
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_from_arrays_torch_layout_is_the_export_mapping():
    # One mapping behind both doors: raw PyTorch tensors named layers.{i}.weight with
    # layout="torch" give the same model as export.from_torch_state_dict (the first Linear after
    # the flatten included: PyTorch's channel-major order, reordered by the engine).
    _, net, engine, x = parity(SMALL, 4, 3)
    names = [f"layers.{i}" for i, l in enumerate(SMALL["layers"]) if l["type"] in ("conv1d", "dense")]
    sd = net.state_dict()
    raw = {}
    for (wk, bk), name in zip(net.weight_keys(), names):
        raw[name + ".weight"] = sd[wk].numpy()
        raw[name + ".bias"] = sd[bk].numpy()
    arrays = export.from_torch_state_dict(SMALL, sd)
    np.testing.assert_array_equal(Model.from_arrays(SMALL, raw, layout="torch").predict(x), Model.from_arrays(SMALL, arrays).predict(x))
    # And the two directions are inverses, tensor by tensor.
    import json
    for name in names:
        w = raw[name + ".weight"]
        back = export.canonical_to_torch(json.dumps(SMALL), name + ".weight", export.torch_to_canonical(json.dumps(SMALL), name + ".weight", w))
        np.testing.assert_array_equal(back, w)
