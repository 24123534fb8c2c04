"""Every error the package raises is an ``EmgHandError``: one ``except`` catches them all, and a
caller tells a bad file (``SessionError``, ``ModelError``) from a bad argument (``RunError``)."""
import ast
import pathlib

import emg_hand

PACKAGE = pathlib.Path(emg_hand.__file__).parent
HIERARCHY = {name for name in dir(emg_hand) if isinstance(getattr(emg_hand, name), type) and issubclass(getattr(emg_hand, name), emg_hand.EmgHandError)}


def raised_names(tree: ast.AST):
    """(line, name) of every ``raise X(...)`` / ``raise X``; a bare ``raise`` re-raises and is skipped."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(exc, ast.Name):
                yield node.lineno, exc.id
            elif isinstance(exc, ast.Attribute):
                yield node.lineno, exc.attr


def test_the_hierarchy_holds_the_native_errors():
    assert {"ModelError", "RunError", "SessionError", "SimError", "VoterError"} <= HIERARCHY


def test_every_raise_in_the_package_is_an_emg_hand_error():
    files = sorted(PACKAGE.rglob("*.py"))
    assert any(p.parent.name == "training" for p in files), "the training modules are scanned too"
    outside = [f"{p.relative_to(PACKAGE)}:{line}: raise {name}" for p in files for line, name in raised_names(ast.parse(p.read_text())) if name not in HIERARCHY]
    assert not outside, "errors outside emg_hand.EmgHandError:\n" + "\n".join(outside)
