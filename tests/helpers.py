"""What several test modules build: seeded scenarios and problems, and a command line run."""

import itertools
import subprocess
import sys

import numpy as np

from mpcq.core.horizon import HorizonModel
from mpcq.core.scenario import Scenario


def random_scenario(seed: int, n: int = 3, m: int = 5, integer_b: bool = False) -> Scenario:
    """A random stable scenario with A != 0 and a non-diagonal R (seeded)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(scale=0.5, size=(n, n))
    B = rng.integers(-2, 3, size=(n, m)).astype(float) if integer_b else rng.normal(size=(n, m))
    H = rng.normal(size=(n, n))
    H -= (np.max(np.linalg.eigvals(H).real) + 0.5) * np.eye(n)
    L = rng.normal(size=(m, m))
    R = 0.02 * (L @ L.T / m + 0.5 * np.eye(m))
    M = rng.normal(size=(n, n))
    return Scenario.from_matrices(
        name=f"random-{seed}",
        A=A,
        B=B,
        h=0.1,
        H=H,
        P=3 * np.eye(n) + M @ M.T,
        Q=np.diag(rng.uniform(0.0, 4.0, n)),
        R=R,
    )


LEVELS = ([-1, 0, 1], [0, 1], [-2, -1, 0, 1, 2])


def general_scenario(
    seed: int, *, switching: bool = True, outputs: int = 1, time_varying: bool = False
) -> Scenario:
    """n = 2, m = 3 with ternary, binary and five-level channels, C ≠ I, w, and (optionally)
    squared and 1-norm switching effort and step limits, and a model that may move per solve."""
    rng = np.random.default_rng(seed)
    n, m = 2, 3
    extra = dict(S=0.1 * np.eye(m) + 0.02, S1=[0.05, 0.1, 0.0], max_step=[1, 1, 2]) if switching else {}
    return Scenario.from_matrices(
        name=f"general-{seed}",
        A=rng.normal(scale=0.3, size=(n, n)),
        B=rng.normal(size=(n, m)),
        h=0.1,
        H=-np.eye(n),
        P=2 * np.eye(outputs),
        Q=np.eye(outputs),
        R=0.05 * np.eye(m),
        C=rng.normal(size=(outputs, n)),
        levels=LEVELS,
        w=rng.normal(scale=0.01, size=n),
        time_varying=time_varying,
        **extra,
    )


def random_problem(sc: Scenario, N: int, rng: np.random.Generator) -> dict:
    return dict(
        x_qs=rng.uniform(-1, 1, sc.n),
        x_ref=None,
        available=rng.random(sc.m) > 0.3,
        reference=rng.normal(size=(N + 1, sc.p)),
        u_prev=np.array([rng.choice(lv) for lv in sc.levels]),
        disturbance=rng.normal(scale=0.01, size=(N, sc.n)),
    )


def solve(mpc, problem):
    p = dict(problem)
    return mpc.solve(p.pop("x_qs"), p.pop("x_ref"), p.pop("available"), **p)


def agree(a, b) -> bool:
    if a.status != b.status:
        return False
    return a.status != "optimal" or abs(a.cost - b.cost) <= 1e-8 * (1 + abs(b.cost))


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "mpcq", *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def assert_clean_failure(proc, words):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert words in lines[0]


def draw(rng, count, n, spread=0.05):
    x_ref = rng.uniform(-1, 1, (count, n)) / np.sqrt(n)
    return x_ref + rng.normal(scale=spread, size=(count, n)), x_ref


def brute_force(sc, horizon, x_qs, x_ref, available=None):
    """The optimum over every ternary sequence (3^(N·m) of them)."""
    model = HorizonModel(sc, horizon)
    m = sc.m
    mask = np.ones(m, bool) if available is None else np.asarray(available)
    levels = [(-1, 0, 1) if mask[i] else (0,) for i in range(m)] * horizon
    U = np.array(list(itertools.product(*levels)), dtype=float).reshape(-1, horizon, m)
    return model.cost(x_qs, x_ref, U).min()
