"""Scenarios: the system ``(A, B)``, the system to emulate ``ẋ = Hx``, the sample time and the weights.

A :class:`Scenario` is validated when it is built, so every other part of mpcq can rely on its shapes
and definiteness. Build one with :func:`~mpcq.core.loading.load_scenario` (a built-in name of
:mod:`mpcq.core.scenarios`, a TOML file or a python-control system) or :meth:`Scenario.from_matrices`.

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

import hashlib
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.linalg

from mpcq.common.checks import normalise_mask
from mpcq.common.errors import MpcqInputError
from mpcq.core.alphabet import MAX_PATTERNS, Alphabet
from mpcq.core.statespace import statespace_keywords, to_statespace

__all__ = ["DEFINITENESS_TOL", "Scenario"]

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


def _as_levels(value: Any, m: int, scenario: str) -> tuple[tuple[int, ...], ...]:
    """``levels``: one list for every channel or one list per channel; integers, distinct, with 0."""
    if value is None:
        return ((-1, 0, 1),) * m
    rows = list(value)
    if rows and not isinstance(rows[0], (list, tuple, np.ndarray)):
        rows = [rows] * m
    if len(rows) != m:
        raise MpcqInputError(
            f"scenario '{scenario}': levels must be one list for all channels or m={m} lists, got {len(rows)}"
        )
    out = []
    for i, row in enumerate(rows):
        try:
            vals = [float(v) for v in row]
        except (TypeError, ValueError):
            raise MpcqInputError(f"scenario '{scenario}': levels of channel {i} must be integers") from None
        if not vals or any(not math.isfinite(v) or v != round(v) for v in vals):
            raise MpcqInputError(
                f"scenario '{scenario}': levels of channel {i} must be integers, got {list(row)}"
            )
        ints = sorted({int(v) for v in vals})
        if len(ints) != len(vals):
            raise MpcqInputError(f"scenario '{scenario}': levels of channel {i} repeat a value: {list(row)}")
        if 0 not in ints:
            raise MpcqInputError(
                f"scenario '{scenario}': levels of channel {i} must contain 0 (a dropped channel is 0), "
                f"got {list(row)}"
            )
        if len(ints) < 2 or max(abs(v) for v in ints) > 127:
            raise MpcqInputError(
                f"scenario '{scenario}': levels of channel {i} need 0 and at least one other level, "
                f"all within [-127, 127]; got {list(row)}"
            )
        out.append(tuple(ints))
    return tuple(out)


def _as_vector(name: str, value: Any, size: int, scenario: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).ravel() if np.ndim(value) else np.full(size, float(value))
    except (TypeError, ValueError):
        raise MpcqInputError(f"scenario '{scenario}': {name} must be numbers") from None
    if arr.shape != (size,):
        raise MpcqInputError(f"scenario '{scenario}': {name} must have {size} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise MpcqInputError(f"scenario '{scenario}': {name} contains NaN or infinite entries")
    return arr


def _flag(data: dict[str, Any], key: str, scenario: str) -> bool:
    """A true/false TOML key (false when absent)."""
    value = data.get(key, False)
    if not isinstance(value, (bool, np.bool_)):
        raise MpcqInputError(f"scenario '{scenario}': {key} must be true or false, got {value!r}")
    return bool(value)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario: the paper's emulation problem (docs/design.md §1) or any member of the
    general finite-control-set class (§5).

    Parameters
    ----------
    name : str
        Short name, recorded in datasets and models.
    A, B : ndarray or None
        Continuous-time system ``ẋ = Ax + Bu`` with ``A`` ``n×n`` and ``B`` ``n×m``; ``None`` when
        the discrete model ``Ad, Bd`` is given directly.
    h : float
        Sample time, ``> 0``.
    H : ndarray or None
        Hurwitz ``n×n`` matrix of the system to emulate, ``ẋ = Hx``; ``None`` for a *tracking*
        scenario, whose every solve needs a ``reference``.
    P, Q, R : ndarray
        Terminal and stage weights on the output error (``p×p``), input weight (``m×m``): ``P``
        positive definite, ``Q`` semidefinite, ``R`` semidefinite (e.g. ``R = 0``, cost on the
        output error and switching only): an MPC of the scenario then needs its Hessian definite
        through the dynamics, or ``allow_singular_R``.
    K : ndarray or None
        The stabilising gain when ``H`` was given as ``A + BK`` (kept for provenance).
    levels : tuple of m tuples of int
        Each channel's level set (sorted, with 0); the paper's ``(-1, 0, 1)`` by default.
    C : ndarray (p×n)
        Output matrix, ``y = C x`` (the identity by default).
    S : ndarray (m×m), S1 : ndarray (m,)
        Squared and 1-norm switching effort on ``Δu_j = u_j − u_{j−1}`` (zero by default).
    max_step : ndarray (m,) of int or None
        Per-channel transition limits ``|Δu_{j,i}| ≤ max_step_i`` (``None``: none).
    w : ndarray (n,)
        Constant affine term of the discrete model, ``x⁺ = Ad x + Bd u + w`` (zero by default).
    time_varying : bool
        The model moves between solves (docs/design.md §7): a solve may take its own ``Ad``, ``Bd``
        and ``w``, so moves are labelled by their patterns (a direction ``Bd u`` changes with
        ``Bd``). Off by default; only a moving ``Bd`` needs it.

    Notes
    -----
    Use :meth:`from_matrices` (or :meth:`from_dict`, :func:`load_scenario`) to build one; it
    validates everything.
    """

    name: str
    A: np.ndarray | None
    B: np.ndarray | None
    h: float
    H: np.ndarray | None
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray | None = None
    allow_singular_R: bool = False
    time_varying: bool = False
    levels: tuple = ()
    C: np.ndarray | None = None
    S: np.ndarray | None = None
    S1: np.ndarray | None = None
    max_step: np.ndarray | None = None
    w: np.ndarray | None = None
    discrete: tuple | None = field(default=None, repr=False)  #: (Ad, Bd) when given directly
    _alphabets: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ factories
    @classmethod
    def from_matrices(
        cls,
        *,
        h: float,
        P: Any,
        Q: Any,
        R: Any,
        A: Any | None = None,
        B: Any | None = None,
        H: Any | None = None,
        K: Any | None = None,
        name: str = "custom",
        allow_singular_R: bool = False,
        time_varying: bool = False,
        levels: Any = None,
        C: Any = None,
        S: Any = None,
        S1: Any = None,
        max_step: Any = None,
        w: Any = None,
        Ad: Any = None,
        Bd: Any = None,
    ) -> Scenario:
        """Build and validate a scenario; ``H`` is given directly, as ``A + B K``, or not at all
        (a tracking scenario); ``Ad, Bd`` may replace ``A, B``.

        A semidefinite ``R`` (e.g. ``R = 0``) is accepted; an MPC of the scenario checks that its
        condensed Hessian is still definite (every input sequence costs something or moves the
        output), which the solvers that factor it need. ``allow_singular_R`` (TOML key
        ``allow_singular_R = true``) accepts a singular Hessian too (e.g. a bridge's common mode, or
        ``R = 0`` with channels that cancel): the exact solvers handle it, the factoring ones refuse
        it in one line.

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
        >>> onoff = Scenario.from_matrices(Ad=[[1.0]], Bd=[[0.1, -0.1]], h=0.1, P=[[1.0]], Q=[[1.0]],
        ...                                R=[[1.0, 0], [0, 1.0]], levels=[0, 1], S1=0.1)
        >>> onoff.tracking, onoff.switching, onoff.levels
        (True, True, ((0, 1), (0, 1)))
        """
        try:
            hf = float(h)
        except (TypeError, ValueError):
            raise MpcqInputError(f"scenario '{name}': h must be a number, got {h!r}") from None
        if not math.isfinite(hf) or hf <= 0:
            raise MpcqInputError(f"scenario '{name}': the sample time h must be > 0, got {h!r}")
        discrete = None
        if Ad is not None or Bd is not None:
            if Ad is None or Bd is None or A is not None or B is not None:
                raise MpcqInputError(
                    f"scenario '{name}': give the continuous model A, B or the discrete model Ad, Bd "
                    "(both matrices of one of them)"
                )
            ad = _as_matrix("Ad", Ad, name)
            n = ad.shape[0]
            _check_shape("Ad", ad, (n, n), name)
            bd = _as_matrix("Bd", Bd, name)
            if bd.shape[0] != n:
                raise MpcqInputError(f"scenario '{name}': Bd must have n={n} rows, got {bd.shape[0]}")
            discrete = (ad, bd)
            a = b = None
            m = bd.shape[1]
        else:
            if A is None or B is None:
                raise MpcqInputError(f"scenario '{name}': missing A and B (or the discrete Ad and Bd)")
            a = _as_matrix("A", A, name)
            n = a.shape[0]
            _check_shape("A", a, (n, n), name)
            b = _as_matrix("B", B, name)
            if b.shape[0] != n:
                raise MpcqInputError(
                    f"scenario '{name}': B must have n={n} rows (one per state), got {b.shape[0]}"
                )
            m = b.shape[1]
        if H is not None and K is not None:
            raise MpcqInputError(
                f"scenario '{name}': give exactly one of H (the system to emulate) or K "
                "(a stabilising gain, H = A + B K), or neither for a tracking scenario"
            )
        k = hm = None
        if K is not None:
            if a is None:
                raise MpcqInputError(f"scenario '{name}': K needs the continuous A, B (H = A + B K); give H")
            k = _as_matrix("K", K, name)
            _check_shape("K", k, (m, n), name)
            hm = a + b @ k
        elif H is not None:
            hm = _as_matrix("H", H, name)
            _check_shape("H", hm, (n, n), name)
        if hm is not None:
            eig = np.linalg.eigvals(hm)
            if np.max(eig.real) >= 0:
                worst = eig[np.argmax(eig.real)]
                raise MpcqInputError(
                    f"scenario '{name}': H must be Hurwitz (all eigenvalues with negative real part); "
                    f"it has eigenvalue {worst:.4g}"
                )
        c = None
        p = n
        if C is not None:
            c = _as_matrix("C", C, name)
            if c.shape[1] != n:
                raise MpcqInputError(f"scenario '{name}': C must have n={n} columns, got {c.shape[1]}")
            p = c.shape[0]
            if np.array_equal(c, np.eye(n)):
                c = None
        if hm is not None and p != n and c is not None:
            pass  # emulation with an output: the default reference is C Φ^j x_ref
        weights = {}
        for wname, value, size, strict in (
            ("P", P, p, True),
            ("Q", Q, p, False),
            ("R", R, m, False),  # semidefinite: the MPC checks its Hessian (HorizonModel)
        ):
            wm = _as_matrix(wname, value, name)
            _check_shape(wname, wm, (size, size), name)
            _check_definite(wname, wm, name, strict=strict)
            weights[wname] = (wm + wm.T) / 2
        s_mat = None
        if S is not None:
            s_mat = _as_matrix("S", S, name)
            _check_shape("S", s_mat, (m, m), name)
            _check_definite("S", s_mat, name, strict=False)
            s_mat = (s_mat + s_mat.T) / 2
            if not np.any(s_mat):
                s_mat = None
        s1 = None
        if S1 is not None:
            s1 = _as_vector("S1", S1, m, name)
            if np.any(s1 < 0):
                raise MpcqInputError(
                    f"scenario '{name}': S1 must be >= 0 (a switching cost), got {s1.tolist()}"
                )
            if not np.any(s1):
                s1 = None
        step = None
        if max_step is not None:
            raw = _as_vector("max_step", max_step, m, name)
            if np.any(raw != np.round(raw)) or np.any(raw < 1):
                raise MpcqInputError(
                    f"scenario '{name}': max_step must be integers >= 1 (the largest |Δu| per step), "
                    f"got {raw.tolist()}"
                )
            step = raw.astype(np.int64)
        lv = _as_levels(levels, m, name)
        if step is not None:
            spans = np.array([max(v) - min(v) for v in lv])
            step = None if np.all(step >= spans) else step  # a limit no transition reaches is none
        wv = None
        if w is not None:
            wv = _as_vector("w", w, n, name)
            if not np.any(wv):
                wv = None
        return cls(
            name=name,
            A=a,
            B=b,
            h=hf,
            H=hm,
            K=k,
            allow_singular_R=bool(allow_singular_R),
            time_varying=bool(time_varying),
            levels=lv,
            C=c,
            S=s_mat,
            S1=s1,
            max_step=step,
            w=wv,
            discrete=discrete,
            **weights,
        )

    #: TOML keys of the general class (docs/design.md §2), beside ``name, A, B, h, H, K, P, Q, R``
    GENERAL_KEYS = ("levels", "C", "S", "S1", "max_step", "w", "Ad", "Bd")
    #: TOML keys that are true or false (off by default)
    FLAGS = ("allow_singular_R", "time_varying")

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, default_name: str = "custom") -> Scenario:
        """Build from a mapping with keys ``name, A, B, h, H|K, P, Q, R`` and optionally
        ``levels, C, S, S1, max_step, w`` and ``Ad, Bd`` instead of ``A, B`` (a parsed TOML file)."""
        name = str(data.get("name", default_name))
        model = ("Ad", "Bd") if ("Ad" in data or "Bd" in data) else ("A", "B")
        missing = [key for key in (*model, "h", "P", "Q", "R") if key not in data]
        if missing:
            raise MpcqInputError(f"scenario '{name}': missing key(s) {', '.join(missing)}")
        known = {"name", "A", "B", "h", "H", "K", "P", "Q", "R", *cls.FLAGS, *cls.GENERAL_KEYS}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MpcqInputError(
                f"scenario '{name}': unknown key '{unknown[0]}'; the keys are {', '.join(sorted(known))}"
            )
        return cls.from_matrices(
            name=name,
            h=data["h"],
            H=data.get("H"),
            K=data.get("K"),
            P=data["P"],
            Q=data["Q"],
            R=data["R"],
            **{flag: _flag(data, flag, name) for flag in cls.FLAGS},
            **{key: data.get(key) for key in ("A", "B", *cls.GENERAL_KEYS)},
        )

    @classmethod
    def from_statespace(
        cls,
        sys: Any,
        *,
        P: Any,
        Q: Any,
        R: Any,
        h: float | None = None,
        H: Any = None,
        K: Any = None,
        name: str | None = None,
        **general: Any,
    ) -> Scenario:
        """The scenario of a python-control ``StateSpace`` (continuous: discretised at ``h``;
        discrete: ``Ad, Bd`` with ``h = sys.dt``; ``sys.C`` is the output matrix; ``D`` must be 0).

        See :func:`mpcq.core.statespace.statespace_keywords`; needs ``pip install 'mpcq[control]'``.
        """
        keys = statespace_keywords(sys, P=P, Q=Q, R=R, h=h, H=H, K=K, name=name, **general)
        return cls.from_matrices(**keys)

    def to_statespace(self) -> Any:
        """The plant as a python-control ``StateSpace``: continuous ``(A, B, C, 0)``, or discrete
        ``(Ad, Bd, C, 0)`` with ``dt = h`` when the discrete model was given (see
        :func:`mpcq.core.statespace.to_statespace`)."""
        return to_statespace(self)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain lists (for TOML, JSON and provenance metadata); keys of the general
        class appear only when they differ from the paper's defaults."""
        out: dict[str, Any] = {"name": self.name, "h": self.h}
        for key in ("A", "B", "H", "P", "Q", "R"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value.tolist()
        if self.K is not None:
            out["K"] = self.K.tolist()
        for flag in self.FLAGS:
            if getattr(self, flag):
                out[flag] = True
        if self.discrete is not None:
            out["Ad"], out["Bd"] = (mat.tolist() for mat in self.discrete)
        if any(lv != (-1, 0, 1) for lv in self.levels):
            same = all(lv == self.levels[0] for lv in self.levels)
            out["levels"] = list(self.levels[0]) if same else [list(lv) for lv in self.levels]
        for key in ("C", "S", "S1", "w"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value.tolist()
        if self.max_step is not None:
            out["max_step"] = [int(v) for v in self.max_step]
        return out

    # ------------------------------------------------------------------ the general class
    @property
    def p(self) -> int:
        """Number of outputs (``n`` when ``C`` is the identity)."""
        return self.n if self.C is None else self.C.shape[0]

    @cached_property
    def Cmat(self) -> np.ndarray:
        """The output matrix ``C`` as an array (the identity by default)."""
        return np.eye(self.n) if self.C is None else self.C

    @cached_property
    def wvec(self) -> np.ndarray:
        """The affine term ``w`` as an array (zeros by default)."""
        return np.zeros(self.n) if self.w is None else self.w

    @cached_property
    def tracking(self) -> bool:
        """No system to emulate: every solve needs a ``reference``."""
        return self.H is None

    @cached_property
    def switching(self) -> bool:
        """Switching terms or step limits: the decision depends on ``u_prev`` and the label set is
        the patterns themselves (docs/design.md §2)."""
        return self.S is not None or self.S1 is not None or self.max_step is not None

    @cached_property
    def pattern_labels(self) -> bool:
        """The label set is the patterns themselves, not the directions ``Bd u``: where switching
        terms make patterns of one direction differ, or the model moves (:attr:`time_varying`)."""
        return self.switching or self.time_varying

    @cached_property
    def ternary(self) -> bool:
        """Every channel has the paper's levels ``{-1, 0, 1}``."""
        return all(lv == (-1, 0, 1) for lv in self.levels)

    @cached_property
    def standard(self) -> bool:
        """The paper's problem shape (§1): ternary channels, ``C = I``, no ``w``, no switching terms,
        a system to emulate. Every solver handles it; the general class needs the general solvers."""
        return (
            self.ternary
            and self.C is None
            and self.w is None
            and not self.pattern_labels
            and not self.tracking
        )

    @cached_property
    def singular_R(self) -> bool:
        """``R`` is only semidefinite (e.g. ``R = 0``): then the MPC's Hessian must be definite
        through the dynamics (checked by :class:`~mpcq.core.horizon.HorizonModel`), unless
        :attr:`allow_singular_R` accepts a singular one."""
        scale = max(1.0, float(np.max(np.abs(self.R))))
        return bool(np.linalg.eigvalsh(self.R).min() <= DEFINITENESS_TOL * scale)

    @cached_property
    def enumerable(self) -> bool:
        """Whether the patterns can be enumerated (at most
        :data:`~mpcq.core.alphabet.MAX_PATTERNS`): only then do the alphabet, labels and the
        ``qdir``/``qres`` features exist."""
        return self.pattern_count <= MAX_PATTERNS

    @cached_property
    def level_table(self) -> tuple[np.ndarray, int]:
        """``(allowed, low)``: ``allowed[i, v - low]`` when level ``v`` is in channel ``i``'s set."""
        low = min(min(lv) for lv in self.levels)
        high = max(max(lv) for lv in self.levels)
        allowed = np.zeros((len(self.levels), high - low + 1), bool)
        for i, lv in enumerate(self.levels):
            allowed[i, np.array(lv) - low] = True
        return allowed, low

    @cached_property
    def pattern_count(self) -> int:
        """How many patterns the level sets give."""
        return math.prod(len(lv) for lv in self.levels)

    @cached_property
    def fingerprint(self) -> str:
        """Hash of the matrices and sample time (the name does not matter): what datasets and
        models record to refuse a scenario they were not made for."""
        data = {k: v for k, v in self.to_dict().items() if k != "name"}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    def to_toml(self) -> str:
        """The scenario in the TOML format that :func:`load_scenario` reads."""
        lines = [f'name = "{self.name}"', f"h = {self.h!r}"]
        for key, value in self.to_dict().items():
            if key in ("name", "h"):
                continue
            if isinstance(value, bool):
                lines.append(f"{key} = {str(value).lower()}")
            elif key in ("levels", "max_step"):
                lines.append(f"{key} = {value!r}")
            elif isinstance(value, list) and value and isinstance(value[0], list):
                rows = ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in value)
                lines.append(f"{key} = [{rows}]")
            elif isinstance(value, list):
                lines.append(f"{key} = [" + ", ".join(repr(float(x)) for x in value) + "]")
        return "\n".join(lines) + "\n"

    # ------------------------------------------------------------------ derived quantities
    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0] if self.A is not None else self.discrete[0].shape[0]

    @property
    def m(self) -> int:
        """Number of input channels."""
        return self.B.shape[1] if self.B is not None else self.discrete[1].shape[1]

    @cached_property
    def _zoh(self) -> tuple[np.ndarray, np.ndarray]:
        if self.discrete is not None:
            return self.discrete
        n, m = self.A.shape[0], self.B.shape[1]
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
        """``e^{Hh}``, one step of the system to emulate (a tracking scenario has none)."""
        if self.H is None:
            raise MpcqInputError(
                f"scenario '{self.name}' is a tracking scenario (no H): give each solve a reference"
            )
        return scipy.linalg.expm(self.H * self.h)

    def alphabet(self, available: Any = None) -> Alphabet:
        """The direction alphabet, restricted to the ``available`` channels (bool mask of length m).

        Cached per mask, so repeated calls are cheap.
        """
        if available is None and None in self._alphabets:  # the common call, on hot paths
            return self._alphabets[None]
        mask = normalise_mask(available, self.m)
        key = None if mask is None else mask.tobytes()
        if key not in self._alphabets:
            if mask is None:
                self._alphabets[key] = Alphabet.build(
                    self.Bd, self.R, self.levels, by_pattern=self.pattern_labels
                )
            else:
                self._alphabets[key] = self.alphabet().restrict(mask)
        return self._alphabets[key]

    def describe(self) -> str:
        """A short multi-line human description."""
        lines = [f"scenario {self.name}: n={self.n} states, m={self.m} channels, h={self.h}"]
        if self.H is not None:
            lines.append(f"eigenvalues of H: {', '.join(f'{e:.4g}' for e in np.linalg.eigvals(self.H))}")
        else:
            lines.append("tracking scenario: every solve takes a reference")
        if not self.ternary:
            lines.append("levels: " + ", ".join(str(list(lv)) for lv in dict.fromkeys(self.levels)))
        extras = [key for key in ("C", "S", "S1", "max_step", "w") if getattr(self, key) is not None]
        if extras:
            lines.append("general terms: " + ", ".join(extras))
        return "\n".join(lines)
