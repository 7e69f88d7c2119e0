"""`import mpcq` reaches the submodules lazily (PEP 562) and stays light."""

import subprocess
import sys

import pytest

import mpcq

HEAVY = ("torch", "cvxpy", "matplotlib", "pandas")


def run_fresh(code: str) -> str:
    """Run ``code`` in a new interpreter (a fresh sys.modules) and return its stdout."""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def test_plain_import_stays_light():
    code = f"import sys, mpcq; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    assert run_fresh(code) == "[]"


def test_submodules_reachable_after_plain_import():
    code = (
        "import sys, mpcq\n"
        "assert 'mpcq.learn.transfer' not in sys.modules and 'mpcq.learn.rl' not in sys.modules\n"
        "assert callable(mpcq.learn.transfer.map_policy)\n"
        "assert mpcq.learn.rl.__name__ == 'mpcq.learn.rl'\n"
        "assert isinstance(mpcq.data.config.GenerationConfig, type)\n"
        "assert mpcq.learn.transfer is sys.modules['mpcq.learn.transfer']\n"
        "print('ok')"
    )
    assert run_fresh(code) == "ok"


def test_unknown_attribute_raises_attribute_error():
    with pytest.raises(AttributeError, match="module 'mpcq' has no attribute 'nonexistent'"):
        mpcq.nonexistent  # noqa: B018
    assert not hasattr(mpcq, "nonexistent")


def test_dir_lists_lazy_submodules_and_public_api():
    names = dir(mpcq)
    for name in ("transfer", "rl", "dataset", "surrogate", *mpcq.__all__):
        assert name in names
