"""The type stub says what the native module takes: every function, method and property of
``_emg_hand.pyi`` exists with the same parameters and defaults, and nothing public is missing."""
import ast
import inspect
import pathlib

import numpy as np
import pytest

import emg_hand
from emg_hand import _emg_hand

STUB = pathlib.Path(emg_hand.__file__).with_name("_emg_hand.pyi")


def stub_defs():
    """(qualified name, ast node) of every def and class of the stub."""
    tree = ast.parse(STUB.read_text())
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            yield node.name, node
        elif isinstance(node, ast.ClassDef):
            yield node.name, node
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    yield f"{node.name}.{item.name}", item


def stub_params(fn: ast.FunctionDef):
    args = fn.args.posonlyargs + fn.args.args
    defaults = [None] * (len(args) - len(fn.args.defaults)) + list(fn.args.defaults)
    out = []
    for a, d in zip(args, defaults):
        if a.arg in ("self", "cls"):
            continue
        out.append((a.arg, inspect.Parameter.empty if d is None else ast.literal_eval(d)))
    return out


def runtime(name: str):
    obj = _emg_hand
    for part in name.split("."):
        obj = obj.__dict__[part] if isinstance(obj, type) else getattr(obj, part)
    return obj


@pytest.mark.parametrize("name,node", list(stub_defs()), ids=lambda v: v if isinstance(v, str) else "")
def test_every_stub_entry_is_the_module_s(name, node):
    # KeyError / AttributeError: the stub names something the module lacks. A pyo3 class's
    # constructor signature is the class's own.
    obj = runtime(name.split(".")[0]) if node.name == "__init__" else runtime(name)
    if isinstance(node, ast.ClassDef):
        assert isinstance(obj, type)
        return
    decorators = {d.id for d in node.decorator_list if isinstance(d, ast.Name)}
    if "property" in decorators:
        assert type(obj).__name__ == "getset_descriptor", f"{name} is a property in the stub, {type(obj).__name__} in the module"
        return
    fn = obj.__func__ if isinstance(obj, (staticmethod, classmethod)) else obj
    sig = inspect.signature(fn)
    got = [(p.name, p.default) for p in sig.parameters.values() if p.name not in ("self", "cls")]
    # pyo3 shows a default it cannot render as `...`; the stub's value is then not checked.
    want = stub_params(node)
    assert [n for n, _ in got] == [n for n, _ in want], f"{name}: module {sig}, stub {[n for n, _ in want]}"
    for (n, g), (_, w) in zip(got, want):
        if g is not Ellipsis:
            assert g == w, f"{name}: parameter {n} defaults to {g!r} in the module, {w!r} in the stub"


def test_the_stub_names_every_public_name_of_the_module():
    names = {n for n, _ in stub_defs()}
    public = {n for n in dir(_emg_hand) if not n.startswith("_")}
    assert public - names == set(), f"in the module but not the stub: {sorted(public - names)}"
    for cls in ("Model", "ClassicalModel", "Voter"):
        members = {n for n in type.__dict__["__dict__"].__get__(runtime(cls)) if not n.startswith("_")}
        missing = {m for m in members if f"{cls}.{m}" not in names}
        assert missing == set(), f"{cls}: in the module but not the stub: {sorted(missing)}"


def test_bad_argument_values_raise_the_package_s_own_error(tmp_path):
    model = pathlib.Path(__file__).resolve().parents[3] / "models" / "table1-sim.safetensors"
    for kwargs, words in (({"precision": "f64"}, "f64"), ({"kernel": "gpu"}, "gpu"), ({"max_batch": 1 << 40}, "max_batch")):
        with pytest.raises(emg_hand.RunError, match=words) as info:
            emg_hand.Model.load(str(model), **kwargs)
        assert isinstance(info.value, emg_hand.EmgHandError)
    windows = np.zeros((4, 200, 8), np.float32)
    with pytest.raises(emg_hand.RunError, match="features must be one of"):
        _emg_hand.ClassicalModel.fit(windows, np.zeros(4, np.int64), ["a"], 2000.0, features="fft")
    with pytest.raises(emg_hand.RunError, match="classifier must be one of"):
        _emg_hand.ClassicalModel.fit(windows, np.zeros(4, np.int64), ["a"], 2000.0, classifier="svm")
    # The stub's keyword is the module's.
    v = emg_hand.Voter(n=3, classes=4)
    assert v.push(class_=2) == (2, False)
