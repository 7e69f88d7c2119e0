import numpy as np
import pytest

import mpcq
from mpcq.core.scenario import Scenario


@pytest.fixture(scope="session")
def paper():
    return mpcq.load_scenario("paper")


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
