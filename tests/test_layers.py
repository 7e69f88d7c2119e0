"""The floors of docs/design.md §4 are a fact of the code: import-linter's layers contract holds, no
module imports another inside a function but for an optional heavy dependency, and every module
declares what it exports."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "mpcq"
#: what a function may import locally: optional or heavy dependencies, loaded only where used
LOCAL_OK = {
    "torch", "cvxpy", "onnx", "onnxruntime", "control", "stable_baselines3", "sb3_contrib", "gurobipy",
    "daqp", "osqp", "pandas", "matplotlib", "pyarrow", "distributed", "rich", "scipy", "typer", "numpy",
    "gym_electric_motor", "numba",
}  # fmt: skip


def modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if "templates" not in p.parts)


def test_the_layers_contract_is_kept():
    lint = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(lint)], capture_output=True, text=True, cwd=PACKAGE.parent)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "1 kept, 0 broken" in proc.stdout


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_no_function_imports_a_module_of_mpcq(path):
    tree = ast.parse(path.read_text())
    local = []
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, ast.Import):
                    local += [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom):
                    local.append(node.module or "")
    wrong = [name for name in local if name.split(".")[0] not in LOCAL_OK]
    assert not wrong, f"{path.name} imports {wrong} inside a function: move it to the top (or the code down)"


@pytest.mark.parametrize(
    "path",
    [p for p in modules() if p.name not in ("__main__.py",)],
    ids=lambda p: str(p.relative_to(PACKAGE.parent)),
)
def test_every_module_declares_its_exports(path):
    tree = ast.parse(path.read_text())
    names = {
        t.id
        for node in tree.body
        if isinstance(node, ast.Assign)
        for t in node.targets
        if isinstance(t, ast.Name)
    }
    assert "__all__" in names or not any(
        isinstance(node, (ast.FunctionDef, ast.ClassDef)) and not node.name.startswith("_")
        for node in tree.body
    ), f"{path} defines public names but no __all__"
