"""Scenarios: the system ``(A, B)``, the system to emulate ``ẋ = Hx``, the sample time and the weights.

A :class:`Scenario` is validated when it is built, so every other part of mpcq can rely on its shapes
and definiteness. Build one with :func:`load_scenario` (a built-in name or a TOML file) or
:meth:`Scenario.from_matrices`.

Examples
--------
>>> import mpcq
>>> sc = mpcq.load_scenario("paper")
>>> sc.n, sc.m, sc.h
(2, 4, 0.05)
>>> sc.alphabet().directions.shape
(25, 2)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg

from mpcq.errors import MpcqInputError

if TYPE_CHECKING:
    from mpcq.alphabet import Alphabet

#: Symmetry and definiteness checks use this tolerance, relative to the matrix's largest entry.
DEFINITENESS_TOL = 1e-10


def _as_matrix(name: str, value: Any, scenario: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise MpcqInputError(
            f"scenario '{scenario}': {name} must be a matrix of numbers given as an array of rows"
        ) from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2:
        raise MpcqInputError(
            f"scenario '{scenario}': {name} must be a 2-D matrix (an array of rows), got {arr.ndim}-D"
        )
    if not np.all(np.isfinite(arr)):
        raise MpcqInputError(f"scenario '{scenario}': {name} contains NaN or infinite entries")
    return arr


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int, int], scenario: str) -> None:
    if arr.shape != shape:
        raise MpcqInputError(
            f"scenario '{scenario}': {name} must be {shape[0]}x{shape[1]}, got {arr.shape[0]}x{arr.shape[1]}"
        )


def _check_definite(name: str, arr: np.ndarray, scenario: str, *, strict: bool) -> None:
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, rtol=0.0, atol=DEFINITENESS_TOL * scale):
        raise MpcqInputError(f"scenario '{scenario}': {name} must be symmetric")
    smallest = float(np.linalg.eigvalsh((arr + arr.T) / 2).min())
    if strict and smallest <= DEFINITENESS_TOL * scale:
        raise MpcqInputError(
            f"scenario '{scenario}': {name} must be positive definite (smallest eigenvalue "
            f"{smallest:.3g}); use e.g. a positive multiple of the identity"
        )
    if not strict and smallest < -DEFINITENESS_TOL * scale:
        raise MpcqInputError(
            f"scenario '{scenario}': {name} must be positive semidefinite (smallest eigenvalue "
            f"{smallest:.3g})"
        )


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated emulation scenario (DESIGN.md §1).

    Parameters
    ----------
    name : str
        Short name, recorded in datasets and models.
    A, B : ndarray
        Continuous-time system ``ẋ = Ax + Bu`` with ``A`` ``n×n`` and ``B`` ``n×m``.
    h : float
        Sample time, ``> 0``.
    H : ndarray
        Hurwitz ``n×n`` matrix of the system to emulate, ``ẋ = Hx``.
    P, Q, R : ndarray
        Terminal, stage-state and input weights: ``P`` positive definite, ``Q`` semidefinite,
        ``R`` (``m×m``) positive definite.
    K : ndarray or None
        The stabilising gain when ``H`` was given as ``A + BK`` (kept for provenance).

    Use :meth:`from_matrices` to build one from array-likes; it validates everything.
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    h: float
    H: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray | None = None
    allow_singular_R: bool = False
    _alphabets: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ factories
    @classmethod
    def from_matrices(
        cls,
        *,
        A: Any,
        B: Any,
        h: float,
        P: Any,
        Q: Any,
        R: Any,
        H: Any | None = None,
        K: Any | None = None,
        name: str = "custom",
        allow_singular_R: bool = False,
    ) -> Scenario:
        """Build and validate a scenario; ``H`` is given directly or as ``A + B K``.

        ``allow_singular_R`` accepts a semidefinite ``R`` (e.g. ``R = 0``, the MPC whose objective
        is the DQN's reward); only the solvers that do not factor ``R`` accept such a scenario.

        Raises
        ------
        MpcqInputError
            With one line naming the faulty field, for any shape, finiteness, stability or
            definiteness problem.

        Examples
        --------
        >>> sc = Scenario.from_matrices(A=[[0.0]], B=[[1.0, -1.0]], h=0.1, H=[[-1.0]],
        ...                             P=[[1.0]], Q=[[1.0]], R=[[1.0, 0], [0, 1.0]], name="1d")
        >>> sc.alphabet().directions.ravel().tolist()
        [-0.2, -0.1, 0.0, 0.1, 0.2]
        """
        a = _as_matrix("A", A, name)
        n = a.shape[0]
        _check_shape("A", a, (n, n), name)
        b = _as_matrix("B", B, name)
        if b.shape[0] != n:
            raise MpcqInputError(
                f"scenario '{name}': B must have n={n} rows (one per state), got {b.shape[0]}"
            )
        m = b.shape[1]
        try:
            hf = float(h)
        except (TypeError, ValueError):
            raise MpcqInputError(f"scenario '{name}': h must be a number, got {h!r}") from None
        if not math.isfinite(hf) or hf <= 0:
            raise MpcqInputError(f"scenario '{name}': the sample time h must be > 0, got {h!r}")
        if (H is None) == (K is None):
            raise MpcqInputError(
                f"scenario '{name}': give exactly one of H (the system to emulate) or K "
                "(a stabilising gain, H = A + B K)"
            )
        k = None
        if K is not None:
            k = _as_matrix("K", K, name)
            _check_shape("K", k, (m, n), name)
            hm = a + b @ k
        else:
            hm = _as_matrix("H", H, name)
            _check_shape("H", hm, (n, n), name)
        eig = np.linalg.eigvals(hm)
        if np.max(eig.real) >= 0:
            worst = eig[np.argmax(eig.real)]
            raise MpcqInputError(
                f"scenario '{name}': H must be Hurwitz (all eigenvalues with negative real part); "
                f"it has eigenvalue {worst:.4g}"
            )
        weights = {}
        for wname, value, size, strict in (
            ("P", P, n, True),
            ("Q", Q, n, False),
            ("R", R, m, not allow_singular_R),
        ):
            w = _as_matrix(wname, value, name)
            _check_shape(wname, w, (size, size), name)
            _check_definite(wname, w, name, strict=strict)
            weights[wname] = (w + w.T) / 2
        return cls(name=name, A=a, B=b, h=hf, H=hm, K=k, allow_singular_R=bool(allow_singular_R), **weights)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, default_name: str = "custom") -> Scenario:
        """Build from a mapping with keys ``name, A, B, h, H|K, P, Q, R`` (a parsed TOML file)."""
        name = str(data.get("name", default_name))
        missing = [key for key in ("A", "B", "h", "P", "Q", "R") if key not in data]
        if missing:
            raise MpcqInputError(f"scenario '{name}': missing key(s) {', '.join(missing)}")
        return cls.from_matrices(
            name=name,
            A=data["A"],
            B=data["B"],
            h=data["h"],
            H=data.get("H"),
            K=data.get("K"),
            P=data["P"],
            Q=data["Q"],
            R=data["R"],
            allow_singular_R=bool(data.get("allow_singular_R", False)),
        )

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain lists (for TOML, JSON and provenance metadata)."""
        out: dict[str, Any] = {"name": self.name, "h": self.h}
        for key in ("A", "B", "H", "P", "Q", "R"):
            out[key] = getattr(self, key).tolist()
        if self.K is not None:
            out["K"] = self.K.tolist()
        if self.allow_singular_R:
            out["allow_singular_R"] = True
        return out

    @cached_property
    def fingerprint(self) -> str:
        """Hash of the matrices and sample time (the name does not matter): what datasets and
        models record to refuse a scenario they were not made for."""
        import hashlib
        import json

        data = {k: v for k, v in self.to_dict().items() if k != "name"}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    def to_toml(self) -> str:
        """The scenario in the TOML format that :func:`load_scenario` reads."""
        lines = [f'name = "{self.name}"', f"h = {self.h!r}"]
        for key, value in self.to_dict().items():
            if isinstance(value, list):
                rows = ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in value)
                lines.append(f"{key} = [{rows}]")
        return "\n".join(lines) + "\n"

    # ------------------------------------------------------------------ derived quantities
    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Number of input channels."""
        return self.B.shape[1]

    @cached_property
    def _zoh(self) -> tuple[np.ndarray, np.ndarray]:
        n, m = self.n, self.m
        block = np.zeros((n + m, n + m))
        block[:n, :n] = self.A
        block[:n, n:] = self.B
        big = scipy.linalg.expm(block * self.h)
        return big[:n, :n].copy(), big[:n, n:].copy()

    @property
    def Ad(self) -> np.ndarray:
        """``e^{Ah}`` (exact zero-order hold, eq. 3)."""
        return self._zoh[0]

    @property
    def Bd(self) -> np.ndarray:
        """``∫₀ʰ e^{As} ds · B`` (exact zero-order hold, eq. 3)."""
        return self._zoh[1]

    @cached_property
    def Phi(self) -> np.ndarray:
        """``e^{Hh}``, one step of the system to emulate."""
        return scipy.linalg.expm(self.H * self.h)

    def alphabet(self, available: Any = None) -> Alphabet:
        """The direction alphabet, restricted to the ``available`` channels (bool mask of length m).

        Cached per mask, so repeated calls are cheap.
        """
        from mpcq.alphabet import Alphabet, normalise_mask

        mask = normalise_mask(available, self.m)
        key = None if mask is None else mask.tobytes()
        if key not in self._alphabets:
            if mask is None:
                self._alphabets[key] = Alphabet.build(self.Bd, self.R)
            else:
                self._alphabets[key] = self.alphabet().restrict(mask)
        return self._alphabets[key]

    def describe(self) -> str:
        """A short multi-line human description."""
        eig = np.linalg.eigvals(self.H)
        return (
            f"scenario {self.name}: n={self.n} states, m={self.m} channels, h={self.h}\n"
            f"eigenvalues of H: {', '.join(f'{e:.4g}' for e in eig)}"
        )


# ---------------------------------------------------------------------- built-ins and loading
def paper() -> Scenario:
    """Section V of the paper: ``H = [[0,1],[-1,-2]]``, ``A = 0``, ``B = [[1,0,-1,0],[0,1,0,1]]``."""
    return Scenario.from_matrices(
        name="paper",
        A=np.zeros((2, 2)),
        B=[[1, 0, -1, 0], [0, 1, 0, 1]],
        h=0.05,
        H=[[0, 1], [-1, -2]],
        P=5 * np.eye(2),
        Q=5 * np.eye(2),
        R=0.05 * np.eye(4),
    )


def paper_rotated() -> Scenario:
    """The paper's transfer target: ``H_o = O H O⁻¹`` with ``O = [[0,1],[-1,0]]``, same channels."""
    base = paper()
    rot = np.array([[0.0, 1.0], [-1.0, 0.0]])
    return Scenario.from_matrices(
        name="paper-rotated",
        A=base.A,
        B=base.B,
        h=base.h,
        H=rot @ base.H @ np.linalg.inv(rot),
        P=base.P,
        Q=base.Q,
        R=base.R,
    )


def paper_skewed() -> Scenario:
    """The paper's Figs. 5/6 target ``H_o = [[-0.5,0],[-1,-2.5]]`` on channels ``B_o = O B``.

    ``O = [[1,.5],[-.5,1]]``.

    Not a similarity of ``paper`` (eigenvalues −0.5, −2.5 vs −1, −1): transfers to it need
    ``--allow-nonsimilar``.
    """
    base = paper()
    skew = np.array([[1.0, 0.5], [-0.5, 1.0]])
    return Scenario.from_matrices(
        name="paper-skewed",
        A=base.A,
        B=skew @ base.B,
        h=base.h,
        H=[[-0.5, 0.0], [-1.0, -2.5]],
        P=base.P,
        Q=base.Q,
        R=base.R,
    )


def reward_matched(sc: Scenario) -> Scenario:
    """The same system with the DQN's objective: ``Q = P = I``, ``R = 0`` (reward ``−‖e‖²``)."""
    return Scenario.from_matrices(
        name=f"{sc.name}-reward",
        A=sc.A,
        B=sc.B,
        h=sc.h,
        H=sc.H,
        P=np.eye(sc.n),
        Q=np.eye(sc.n),
        R=np.zeros((sc.m, sc.m)),
        allow_singular_R=True,
    )


def ternary16(seed: int = 0) -> Scenario:
    """n = 3 states, m = 16 channels with a seeded random ternary ``B``: 3^16 patterns, too many for
    an alphabet (the large-channel benchmark of the exact solvers)."""
    rng = np.random.default_rng(seed)
    B = rng.integers(-1, 2, size=(3, 16)).astype(float)
    H = np.array([[-1.0, 0.5, 0.0], [-0.5, -1.0, 0.2], [0.0, -0.2, -1.5]])
    return Scenario.from_matrices(
        name="ternary16",
        A=np.zeros((3, 3)),
        B=B,
        h=0.05,
        H=H,
        P=5 * np.eye(3),
        Q=5 * np.eye(3),
        R=0.05 * np.eye(16),
    )


BUILTIN_SCENARIOS = {
    "paper": paper,
    "paper-rotated": paper_rotated,
    "paper-skewed": paper_skewed,
    "ternary16": ternary16,
}


def load_scenario(spec: str | Path | Scenario = "paper") -> Scenario:
    """A built-in scenario (``paper``, ``paper-rotated``, ``paper-skewed``, ``ternary16``) or a TOML file.

    Parameters
    ----------
    spec : str, Path or Scenario
        A built-in name, or a path to a TOML file with top-level keys ``name, A, B, h, H`` (or
        ``K``), ``P, Q, R`` (matrices as arrays of rows). A :class:`Scenario` is returned as is.

    Raises
    ------
    MpcqInputError
        Unknown name, unreadable or malformed file, or any validation fault.

    Examples
    --------
    >>> load_scenario("paper").Phi.shape
    (2, 2)
    """
    if isinstance(spec, Scenario):
        return spec
    text = str(spec)
    if text in BUILTIN_SCENARIOS:
        return BUILTIN_SCENARIOS[text]()
    path = Path(text)
    if not path.exists():
        raise MpcqInputError(
            f"no built-in scenario or file named '{text}'; built-ins: "
            f"{', '.join(BUILTIN_SCENARIOS)}, or give the path of a TOML scenario file"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise MpcqInputError(f"cannot read scenario file {path}: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise MpcqInputError(f"scenario file {path} is not valid TOML: {err}") from None
    return Scenario.from_dict(data, default_name=path.stem)
