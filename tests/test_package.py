"""`import mpcq` loads the light floors only and reaches the others lazily (PEP 562); every public
name stays importable from `mpcq`."""

import subprocess
import sys

import pytest

import mpcq

HEAVY = ("torch", "cvxpy", "matplotlib", "pandas", "numba", "gymnasium", "pyarrow")
LAYERS = ("common", "core", "solvers", "loop", "data", "learn", "evaluate", "deploy", "apps", "cli")


def run_fresh(code: str) -> str:
    """Run ``code`` in a new interpreter (a fresh sys.modules) and return its stdout."""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def test_plain_import_stays_light():
    code = f"import sys, mpcq; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    assert run_fresh(code) == "[]"


def test_layers_and_the_transfer_name_are_reached_lazily():
    code = (
        "import sys, mpcq\n"
        "assert 'mpcq.learn' not in sys.modules and 'mpcq.data' not in sys.modules\n"
        "assert callable(mpcq.transfer.map_policy)\n"
        "assert mpcq.transfer is sys.modules['mpcq.learn.transfer']\n"
        "assert mpcq.learn.rl.__name__ == 'mpcq.learn.rl'\n"
        "assert isinstance(mpcq.data.GenerationConfig, type)\n"
        "print('ok')"
    )
    assert run_fresh(code) == "ok"


def test_load_policy_knows_every_format_from_the_top_level():
    code = (
        "import mpcq\n"
        "from mpcq.learn.checkpoint import _FORMATS, _NETWORKS\n"
        "assert mpcq.load_policy is mpcq.learn.checkpoint.load_policy\n"
        "print(sorted(f.name for f in _FORMATS), sorted(_NETWORKS))"
    )
    assert run_fresh(code) == "['onnx', 'sb3-zip'] ['channels', 'classes']"


def test_unknown_attribute_raises_attribute_error():
    with pytest.raises(AttributeError, match="module 'mpcq' has no attribute 'nonexistent'"):
        mpcq.nonexistent  # noqa: B018
    assert not hasattr(mpcq, "nonexistent")


def test_dir_lists_the_layers_and_the_public_api():
    names = dir(mpcq)
    for name in ("transfer", *LAYERS, *mpcq.__all__):
        assert name in names
    for name in mpcq.__all__:
        assert getattr(mpcq, name) is not None
