"""``mpcq codegen``: dependency-free C99 of the exact branch and bound for one scenario and horizon.

:func:`generate_c` writes ``mpcq_solver.h``, ``mpcq_solver.c`` and a ``README.md`` (docs/design.md
§6): the matrices, the pattern table, the label sets and the LQ bound terms of
:class:`~mpcq.core.horizon.HorizonModel` baked in as exact (hexadecimal) doubles, the search
iterative with fixed-size arrays (libm only, no allocation, no recursion). One engine serves both
entry points: the state-space, two-pass branch and bound of :mod:`mpcq.solvers.kernels.general`
(pass 0 in bound order finds ``J*``; pass 1 in label order returns the lexicographically smallest
label sequence within ``1e-9·(1+|J*|)``, the canonical answer of ``exact``). Pass 1 is skipped when
pass 0 proves that nothing else came within the tolerance (every cut subtree and every other leaf
was worth more), which leaves the answer unchanged.

Channel masks are handled at run time exactly as :meth:`Scenario.alphabet` does: every pattern is
baked with its cost, and per step the C code gives each direction its cheapest *available* pattern
(cost ties within ``1e-12`` relative go to the smallest pattern index).

:func:`compile_shared` builds the generated code with a small batch and timing driver into a shared
library, and :class:`CSolver` calls it through ``ctypes`` (tests and ``benchmarks/codegen.py``).

The C text is kept in the ``templates`` folder next to this module (package data, ``TEMPLATES``):
``mpcq_solver.h.in`` becomes the header; ``mpcq_solver.c.in`` (the source's comment, types and baked
tables) followed by ``engine.c`` (the search) becomes the source; ``mpcq_batch.c`` is the driver.
Generated values go in ``@NAME@`` placeholders, ``//@if NAME`` ... ``//@endif`` lines enclose parts
that only some scenarios get, and ``//@ ...`` lines are notes on the template (each says at its top
what is filled in); ``_fill`` does all of the substitution.

Examples
--------
>>> import tempfile, mpcq
>>> from mpcq.deploy.codegen import generate_c
>>> with tempfile.TemporaryDirectory() as tmp:
...     [p.name for p in generate_c(mpcq.load_scenario("paper"), 3, tmp)]
['mpcq_solver.h', 'mpcq_solver.c', 'README.md']
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.checks import as_state, as_states, step_masks
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.common.version import __version__
from mpcq.core.alphabet import all_patterns, pattern_codes
from mpcq.core.horizon import HorizonModel, instance, stage_model
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario
from mpcq.loop.observer import Observer
from mpcq.solvers.general import lq_bound, transition_costs
from mpcq.solvers.kernels.general import split_model
from mpcq.solvers.kernels.lq import ginv_of_symmetric_part

__all__ = [
    "CBatch",
    "CSolver",
    "MAX_LABELS",
    "MAX_PATTERNS",
    "OPTIMAL",
    "BUDGET",
    "INFEASIBLE",
    "BAD_INPUT",
    "STRICT_FLAGS",
    "bound_factors",
    "compile_object",
    "compile_shared",
    "generate_c",
]

#: Return codes of the generated entry points (also ``#define``d in the header).
OPTIMAL, BUDGET, INFEASIBLE, BAD_INPUT = 0, 1, 2, 3
#: Every pattern is baked: refused beyond this many (3^8, e.g. 8 ternary or 12 binary channels).
MAX_PATTERNS = 3**8
#: Labels per step (directions, or patterns when switching terms apply); with switching terms the
#: transition-cost table has MAX_SWITCHING_LABELS² entries.
MAX_LABELS = 729
MAX_SWITCHING_LABELS = 243
#: The flags the tests build the generated code with (it must stay clean under them).
STRICT_FLAGS = ("-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
FILES = ("mpcq_solver.h", "mpcq_solver.c", "README.md")
#: The C templates (package data, see :func:`_fill`): ``mpcq_solver.h.in``, ``mpcq_solver.c.in``
#: (comment, types and tables of the source), ``engine.c`` (the search) and ``mpcq_batch.c``.
TEMPLATES = Path(__file__).parent / "templates"


# ---------------------------------------------------------------------- numbers and arrays as C text
def _num(x: float) -> str:
    """A double as an exact C99 literal (hexadecimal floating constant)."""
    x = float(x)
    if np.isnan(x):
        raise MpcqInputError("codegen: a baked constant is NaN; check the scenario's matrices")
    if np.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    return float.hex(x)


def _array(values: np.ndarray, fmt=_num, per_line: int = 4, indent: int = 4) -> str:
    """A C initializer for an array of any rank (innermost rows broken every ``per_line`` items)."""
    arr = np.asarray(values)
    pad = " " * indent
    if arr.ndim == 1:
        items = [fmt(v) for v in arr]
        lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
        if len(lines) <= 1:
            return "{" + (lines[0] if lines else "") + "}"
        return "{\n" + ",\n".join(pad + line for line in lines) + "\n" + " " * (indent - 4) + "}"
    inner = [_array(sub, fmt, per_line, indent + 4) for sub in arr]
    return "{\n" + ",\n".join(pad + s for s in inner) + "\n" + " " * (indent - 4) + "}"


def _int(v: Any) -> str:
    return str(int(v))


def _ulong(v: Any) -> str:
    return f"{int(v)}ul"


# ---------------------------------------------------------------------- what is baked
@dataclass(frozen=True)
class _Baked:
    """Every table of the generated solver, from the scenario and horizon."""

    model: HorizonModel
    bound: Any  #: :func:`~mpcq.solvers.general.lq_bound` of the model: the bound the C searches with
    patterns: np.ndarray  #: (NP, m) int8, canonical order (row = pattern index)
    pattern_cost: np.ndarray  #: (NP,) uᵀRu
    support: np.ndarray  #: (NP,) bit i set where u_i != 0
    label_start: np.ndarray  #: (K+1,) patterns of label k: label_patterns[start[k]:start[k+1]]
    label_patterns: np.ndarray  #: (NP,) pattern indices grouped by label, ascending within a label
    directions: np.ndarray  #: (K, n)
    moves: np.ndarray  #: (K, nz) each label's move in the bound's state: Bd u, then u with switching terms
    dSd: np.ndarray  #: (N, K) dᵀ S_{j+1} d of the moves
    full_patterns: np.ndarray  #: (K,) the unmasked alphabet's pattern index per label
    full_costs: np.ndarray  #: (K,)
    level_index: np.ndarray  #: (m, span) position of level low+v in channel i's set, -1 if absent
    radix: np.ndarray  #: (m,)
    low: int
    trans: np.ndarray | None  #: (K, K) switching cost between labels (inf: step limit)


def _bake(sc: Scenario, N: int) -> _Baked:
    model = HorizonModel(sc, N)
    m = sc.m
    if sc.pattern_count > MAX_PATTERNS:
        raise MpcqInputError(
            f"codegen bakes every activation pattern: scenario '{sc.name}' has {sc.pattern_count:,} "
            f"(m={m}), the limit is {MAX_PATTERNS:,} (e.g. m <= 8 ternary channels); use a scenario "
            "with fewer channels"
        )
    full = sc.alphabet()
    K = len(full)
    limit = MAX_SWITCHING_LABELS if sc.switching else MAX_LABELS
    if limit < K:
        raise MpcqInputError(
            f"codegen takes up to {limit} labels per step, scenario '{sc.name}' has {K}; use a "
            "scenario with fewer channels or levels"
        )
    pats = all_patterns(m, sc.levels)
    index, radix = pattern_codes(sc.levels)
    low = min(min(lv) for lv in sc.levels)
    plabel = np.asarray(full._pattern_label)
    grouped = np.argsort(plabel, kind="stable")
    start = np.searchsorted(plabel[grouped], np.arange(K + 1))
    support = ((pats != 0).astype(np.int64) << np.arange(m)).sum(axis=1)
    full_idx = index[np.arange(m)[None, :], full.patterns.astype(np.int64) - low] @ radix
    bound = lq_bound(model)
    S = bound.S
    moves = np.asarray(full.directions, float)
    if sc.switching:  # the bound's state is (x, u_prev): a move also sets u_prev to its pattern
        moves = np.concatenate([moves, np.asarray(full.patterns, float)], axis=1)
    D = np.broadcast_to(moves, (N, K, moves.shape[1]))
    # the same expression as the general solver's pack, so the bound terms are the same numbers
    dSd = np.einsum("jka,jab,jkb->jk", D, S[1:], D)
    trans = None
    if sc.switching:
        trans = transition_costs(model, full.patterns, full.patterns)
    return _Baked(
        model=model,
        bound=bound,
        patterns=pats,
        pattern_cost=np.asarray(full._pattern_cost, float),
        support=support,
        label_start=start,
        label_patterns=grouped,
        directions=np.asarray(full.directions, float),
        moves=moves,
        dSd=dSd,
        full_patterns=full_idx,
        full_costs=np.asarray(full.costs, float),
        level_index=index,
        radix=radix,
        low=low,
        trans=trans,
    )


def bound_factors(sc: Scenario, bound: Any) -> tuple[np.ndarray, np.ndarray]:
    """The factors ``S_{j+1}G_j M_j⁻`` (N, nz, m) and ``M_j⁻`` (N, m, m) of the recursion's ``K_j = I −
    S_{j+1}G_j M_j⁻G_jᵀ`` and ``L_j = G_j M_j⁻G_jᵀ`` for :func:`~mpcq.solvers.general.lq_bound`'s
    fixed model (``G = Bd``, or ``[[Bd], [I]]`` on the state ``(x, u_prev)``), with the recursion's
    ``S`` (before the input cost is taken back out) and the same generalised inverse
    (:func:`~mpcq.solvers.kernels.lq.ginv_of_symmetric_part`): what the generated ``prepare`` takes instead
    of ``K`` and ``L``, ``nz·m`` and ``m²`` numbers per stage against ``2·nz²``."""
    S = bound.S.copy()
    n, nz, m = sc.n, bound.S.shape[1], sc.m
    G = np.array(sc.Bd, dtype=float)
    if nz > n:
        S[1:, n:, n:] += bound.W[0, n:, n:]
        G = np.concatenate([G, np.eye(m)])
    N = len(S) - 1
    sgmi, mi = np.zeros((N, nz, m)), np.zeros((N, m, m))
    scratch, perm = np.zeros((m, m)), np.zeros(m, dtype=np.int64)
    for j in range(N):
        SG = S[j + 1] @ G
        ginv_of_symmetric_part(bound.R + G.T @ SG, mi[j], scratch, perm)
        sgmi[j] = SG @ mi[j]
    return sgmi, mi


def _safe(text: str) -> str:
    """Text for a C comment (no comment terminators, printable ASCII)."""
    return "".join(ch if 32 <= ord(ch) < 127 else "?" for ch in text).replace("*/", "* /")


# ---------------------------------------------------------------------- the C templates
_PLACEHOLDER = re.compile(r"@([A-Z][A-Z0-9_]*)@")


@functools.cache
def _template(name: str) -> str:
    """The text of template ``name`` in :data:`TEMPLATES` without its notes (``//@ ...`` lines)."""
    text = (TEMPLATES / name).read_text(encoding="utf-8")
    return "\n".join(line for line in text.split("\n") if not (line == "//@" or line.startswith("//@ ")))


def _fill(name: str, values: dict[str, Any] | None = None, sections: dict[str, bool] | None = None) -> str:
    """Template ``name`` of :data:`TEMPLATES` filled in: the one place where C text is substituted.

    The scheme (each template says at its top what it takes):

    * ``//@ ...`` lines are notes about the template and are dropped;
    * the lines between ``//@if NAME`` and ``//@endif`` (not nested) are kept where
      ``sections[NAME]`` is true and dropped otherwise; the two marker lines are always dropped;
    * every ``@NAME@`` left is replaced by ``str(values[NAME])``, in one pass (a value's own text is
      never substituted again).

    The markers are ``//`` comments, so a template without ``@NAME@`` outside comments stays valid C.
    A kept placeholder or a section without a value, a value or section that the template never
    names, and an unclosed section raise :class:`RuntimeError` (a broken template, not bad input).
    """
    values, sections = values or {}, sections or {}
    text = _template(name)
    named = set(_PLACEHOLDER.findall(text))
    lines, section, seen = [], None, set()
    for line in text.split("\n"):
        if line.startswith("//@if "):
            if section is not None:
                raise RuntimeError(f"template {name}: section {line[6:]!r} inside section {section!r}")
            section = line[6:].strip()
            if section not in sections:
                raise RuntimeError(f"template {name}: no value for section {section!r}")
            seen.add(section)
        elif line == "//@endif":
            if section is None:
                raise RuntimeError(f"template {name}: //@endif without //@if")
            section = None
        elif section is None or sections[section]:
            lines.append(line)
    if section is not None:
        raise RuntimeError(f"template {name}: section {section!r} is not closed")
    unknown = sorted(set(values) - named) + sorted(set(sections) - seen)
    if unknown:
        raise RuntimeError(f"template {name} has no {', '.join(unknown)}")

    def value(match: re.Match) -> str:
        if match.group(1) not in values:
            raise RuntimeError(f"template {name}: no value for @{match.group(1)}@")
        return str(values[match.group(1)])

    return _PLACEHOLDER.sub(value, "\n".join(lines))


def _about(sc: Scenario, N: int) -> dict[str, Any]:
    """The values of the file comments: version, scenario name and fingerprint, horizon."""
    return {"VERSION": __version__, "SCENARIO": _safe(sc.name), "FINGERPRINT": sc.fingerprint, "HORIZON": N}


def _observer_sizes(observer: Observer | None) -> dict[str, int]:
    """``N_ESTIMATED``, ``N_MEASURED``, ``N_DISTURBANCES`` of the observer (zeros without one)."""
    if observer is None:
        return {"N_ESTIMATED": 0, "N_MEASURED": 0, "N_DISTURBANCES": 0}
    nd = 0 if observer.disturbance is None else observer.disturbance.shape[1]
    return {"N_ESTIMATED": observer.gain.shape[0], "N_MEASURED": observer.Cm.shape[0], "N_DISTURBANCES": nd}


def _header(sc: Scenario, bk: _Baked, N: int, budget: int, moving: bool, observer: Observer | None) -> str:
    """``mpcq_solver.h``: the template ``mpcq_solver.h.in``."""
    values = {
        **_about(sc, N),
        "N_STATES": sc.n,
        "N_INPUTS": sc.m,
        "N_OUTPUTS": sc.p,
        "N_LABELS": len(bk.directions),
        "NODE_BUDGET": budget,
        "HAS_XREF": 0 if sc.tracking else 1,
        "TIME_VARYING": int(moving),
        **_observer_sizes(observer),
        "OPTIMAL": OPTIMAL,
        "BUDGET": BUDGET,
        "INFEASIBLE": INFEASIBLE,
        "BAD_INPUT": BAD_INPUT,
    }
    sections = {"XREF": not sc.tracking, "MOVING": moving, "OBSERVER": observer is not None}
    return _fill("mpcq_solver.h.in", values, sections)


def _tables(sc: Scenario, bk: _Baked, moving: bool, observer: Observer | None) -> dict[str, str]:
    """The values of the ``static const`` tables in ``mpcq_solver.c.in`` (C initializers)."""
    model = bk.model
    bound = bk.bound
    S, T, *_ = split_model(bound.M, bound.CQP, model.N)
    sgmi, mi = bound_factors(sc, bound)
    K = len(bk.directions)
    out = {
        "NPAT": str(len(bk.patterns)),
        "SWITCHING": "1" if sc.switching else "0",
        "LEVEL_LOW": str(bk.low),
        "LEVEL_SPAN": str(bk.level_index.shape[1]),
        "MOVING": str(int(moving)),
        "AD": _array(sc.Ad),
        "CM": _array(sc.Cmat),
        "QW": _array(sc.Q),
        "PW": _array(sc.P),
        "WA": _array(sc.wvec),
        "BD": _array(sc.Bd),
        "SR": _array(S),
        "TR": _array(T),
        "SGMI": _array(sgmi),
        "MI": _array(mi),
        "DIR": _array(bk.moves),
        "DSD": _array(bk.dSd),
        "PAT": _array(bk.patterns, _int, per_line=16),
        "PCOST": _array(bk.pattern_cost),
        "PSUP": _array(bk.support, _ulong, per_line=12),
        "LSTART": _array(bk.label_start, _int, per_line=16),
        "LPAT": _array(bk.label_patterns, _int, per_line=16),
        "LVL": _array(bk.level_index, _int, per_line=16),
        "RADIX": _array(bk.radix, _int, per_line=16),
        "FULL_LABELS": _array(np.arange(K), _int, per_line=16, indent=8),
        "FULL_PATTERNS": _array(bk.full_patterns, _int, per_line=16, indent=8),
        "FULL_COSTS": _array(bk.full_costs, indent=8),
    }
    if moving:
        out["WZ"] = _array(bound.W)
        out["RW"] = _array(bound.R)
        out["LPATD"] = _array(bk.patterns[bk.full_patterns].astype(float))
    if observer is not None:
        sizes = _observer_sizes(observer)
        out.update(N_ESTIMATED=str(sizes["N_ESTIMATED"]), N_MEASURED=str(sizes["N_MEASURED"]))
        out.update(OBS_GAIN=_array(observer.gain), OBS_CM=_array(observer.Cm))
        if observer.disturbance is not None:
            out.update(N_DISTURBANCES=str(sizes["N_DISTURBANCES"]), OBS_G=_array(observer.disturbance))
    if bk.trans is not None:
        out["TRANS"] = _array(bk.trans)
    if not sc.tracking:
        out["PHIP"] = _array(model.phi_powers)
    return out


def _source(sc: Scenario, bk: _Baked, N: int, moving: bool, observer: Observer | None) -> str:
    """``mpcq_solver.c``: the template ``mpcq_solver.c.in`` (comment, types, tables), then ``engine.c``."""
    watched = observer is not None
    sections = {
        "SWITCHING": bk.trans is not None,
        "XREF": not sc.tracking,
        "FIXED": not moving,
        "MOVING": moving,
        "OBSERVER": watched,
        "OBS_DISTURBANCE": watched and observer.disturbance is not None,
    }
    top = _fill("mpcq_solver.c.in", {**_about(sc, N), **_tables(sc, bk, moving, observer)}, sections)
    engine = {"XREF": not sc.tracking, "MOVING": moving, "OBSERVER": watched}
    return top + "\n" + _fill("engine.c", sections=engine)


def _stack_bytes(sc: Scenario, N: int, K: int, moving: bool = False) -> int:
    """Stack use of one solve: the search state, the masked label tables and (a bound on) the
    locals of the call chain (gcc -fstack-usage agrees within a few percent); with a model per
    solve, its stages and the cost-to-go recursion's locals too. The bound's state has ``nz``
    entries (``n + m`` with switching terms)."""
    n, p, m = sc.n, sc.p, sc.m
    nz = n + m if sc.switching else n
    work = N * (8 + 8 + 12 * K + 16) + (N + 1) * (8 * p + 16 * nz + 16) + 64
    tables = N * (4 + 16 * K)
    model = 0
    if moving:
        model = 8 * (N * n * n + N * n + N * n * m + (N + 1) * nz * nz + N * nz * nz + N * nz * m)
        model += 8 * (N * m * m + N * K * nz + N * K)
        model += 8 * (nz * m + (3 + N) * m * m + nz * nz + nz)
    return work + tables + model + 1024


def _readme(sc: Scenario, bk: _Baked, N: int, budget: int, moving: bool, observer: Observer | None) -> str:
    K = len(bk.directions)
    general_only = sc.tracking
    lines = [
        f"# mpcq_solver: exact MPC of `{sc.name}` at horizon N = {N}",
        "",
        f"Generated by mpcq {__version__} with `mpcq codegen --scenario {sc.name} --horizon {N}"
        + (" --time-varying" if moving else "")
        + (f" --observer {observer.kind}" if observer is not None else "")
        + (f" --node-budget {budget}`" if budget else "`")
        + f"; scenario fingerprint `{sc.fingerprint}` (a hash of its matrices, weights and sample time:",
        "regenerate when it changes). The same scenario and horizon always give byte-identical files.",
        "",
        "## What it solves",
        "",
        "The finite-control-set MPC of docs/design.md §1/§2, exactly:",
        "",
        "    J = Σ_{j<N} [ (y_j−r_j)ᵀQ(y_j−r_j) + u_jᵀRu_j + Δu_jᵀSΔu_j + s1ᵀ|Δu_j| ] + (y_N−r_N)ᵀP(y_N−r_N)",
        "    x_0 = x_qs, x_{j+1} = Ad x_j + Bd u_j + w, y_j = C x_j, Δu_j = u_j − u_{j−1}, u_{−1} = u_prev",
        "",
        f"with n = {sc.n} states, m = {sc.m} channels, p = {sc.p} outputs, levels "
        + ", ".join(str(list(lv)) for lv in dict.fromkeys(sc.levels))
        + f", {len(bk.patterns)} patterns, {K} labels per step"
        + (" (patterns: switching terms or step limits apply)" if sc.switching else " (directions Bd u)")
        + ".",
        "The search is a depth-first branch and bound over each step's labels with the unconstrained LQ",
        "cost-to-go as its bound"
        + (
            " (on the state `(x, u_prev)`, the switching effort bounded by a quadratic weight on the"
            " increments: docs/design.md §5)"
            if sc.switching
            else ""
        )
        + "; it returns the lexicographically smallest optimal label sequence",
        "within `1e-9·(1+|J*|)`, the canonical answer of mpcq's `exact` solver, and `J` with the `j = 0`",
        "state term included (so it equals `mpcq.MPC(...).solve(...).cost`).",
        "",
        "Units are the scenario's: states, references and outputs as in its matrices, `u` in integer",
        f"levels, `J` dimensionless; one step is h = {sc.h!r} time units of the continuous model.",
        "",
        "## Interface (`mpcq_solver.h`)",
        "",
        "```c",
    ]
    if not general_only:
        lines += [
            "int mpcq_solve(const double *x_qs, const double *x_ref, const unsigned char *available,",
            "               signed char *u, double *cost);",
        ]
    lines += [
        "int mpcq_solve_general(const double *x_qs, const double *reference, const signed char *u_prev,",
        "                       const unsigned char *available, signed char *u, double *cost);",
    ]
    if observer is not None:
        lines += [
            "void mpcq_correct(double *x_hat, const double *y);",
            "void mpcq_predict(double *x_hat, const signed char *u);",
        ]
    if moving:
        lines += [
            "int mpcq_solve_moving(const double *x_qs, const double *reference, const signed char *u_prev,",
            "                      const unsigned char *available, const double *ad, const double *bd,",
            "                      const double *w, signed char *u, double *cost);",
        ]
    lines += [
        "```",
        "",
        f"* `x_qs`{'' if general_only else ', `x_ref`'}: {sc.n} doubles. `reference`: (N+1)·p = "
        f"{(N + 1) * sc.p} doubles, r_0..r_N row-major.",
        f"* `u_prev`: {sc.m} signed chars or NULL (= 0). `available`: N·m = {N * sc.m} bytes, per-step "
        "channel masks row-major (nonzero = available), or NULL for every channel.",
        f"* `u` (out): N·m = {N * sc.m} signed chars, row-major; apply `u[0..m-1]`. `cost` (out): "
        "`J` of `u`.",
    ]
    if general_only:
        lines.append(
            "* The scenario has no system to emulate (no `H`), so only `mpcq_solve_general` exists "
            "(`MPCQ_HAS_XREF` is 0)."
        )
    else:
        lines.append("* `mpcq_solve` is `mpcq_solve_general` with `r_j = C Φ^j x_ref` and `u_prev = 0`.")
    if moving:
        lines.append(
            "* `mpcq_solve_moving` takes this solve's model (docs/design.md §7): "
            f"`ad` N·n·n = {N * sc.n**2}, `bd` N·n·m = {N * sc.n * sc.m}, `w` N·n = {N * sc.n} doubles, "
            "each stage's row-major, or NULL for the scenario's (held); it computes the LQ cost-to-go of "
            "those stages per solve and answers as `MPC.solve(..., Ad=, Bd=, w=)`. `mpcq_solve_general` "
            "(and `mpcq_solve`) use the scenario's model."
        )
    if observer is not None:
        sizes = _observer_sizes(observer)
        lines.append(
            f"* The {observer.kind} observer (gain baked in): keep an estimate `x_hat` of "
            f"{sizes['N_ESTIMATED']} doubles (the state, then {sizes['N_DISTURBANCES']} disturbances), "
            f"call `mpcq_correct(x_hat, y)` with the {sizes['N_MEASURED']} measurements, solve from "
            "`x_hat`, then `mpcq_predict(x_hat, u)` with the applied pattern."
        )
    lines += [
        "* The scenario's constant affine term `w` is baked in; a per-solve disturbance preview "
        "(`disturbance=` of `MPC.solve`) is not supported.",
        "",
        "Return codes:",
        "",
        "| code | macro | meaning |",
        "|---|---|---|",
        "| 0 | `MPCQ_OPTIMAL` | proven optimal: `u` is the canonical optimum, `cost` is `J*` |",
        "| 1 | `MPCQ_BUDGET` | the node budget stopped the search: `u` is the best (feasible) sequence "
        "found, `cost ≥ J*` |",
        "| 2 | `MPCQ_INFEASIBLE` | step limits and the masks admit no sequence: `u = 0`, `cost = +inf` |",
        "| 3 | `MPCQ_BAD_INPUT` | `u_prev` has an entry outside its channel's level set (general "
        "entry only) |",
        "",
        "Node budget: "
        + (
            f"{budget} search nodes per solve (`MPCQ_NODE_BUDGET`). "
            if budget
            else "none (`MPCQ_NODE_BUDGET` 0: every solve is proven optimal). "
        )
        + "The budget is checked once a first feasible sequence is known (without step limits after "
        "exactly N nodes), so status 1 always comes with a feasible `u`.",
        "",
        "## Build",
        "",
        "```sh",
        "cc -O2 -std=c99 -c mpcq_solver.c            # libm only: link the program with -lm",
        "```",
        "",
        "The code is C99, clean under `-Wall -Wextra -Werror -pedantic`, allocates nothing, has no",
        "recursion and keeps no global state (reentrant). Every constant is an exact hexadecimal double.",
        f"One solve uses at most about {_stack_bytes(sc, N, K, moving):,} bytes of stack.",
        "",
    ]
    return "\n".join(lines)


def generate_c(
    scenario: Scenario | str,
    horizon: int,
    out_dir: str | Path,
    *,
    node_budget: int | None = None,
    time_varying: bool = False,
    observer: Observer | None = None,
) -> list[Path]:
    """Write ``mpcq_solver.h``, ``mpcq_solver.c`` and ``README.md`` into ``out_dir`` (atomically).

    Parameters
    ----------
    scenario : Scenario or str
        The scenario (or a name / TOML path); its patterns must be enumerable
        (at most :data:`MAX_PATTERNS`).
    horizon : int
        The prediction horizon ``N >= 1``.
    out_dir : path
        Created if needed; the three files are replaced.
    node_budget : int, optional
        Search nodes per solve after which the solver returns its best sequence with status 1.
    time_varying : bool
        Add ``mpcq_solve_moving``, whose model (each stage's ``Ad``, ``Bd``, ``w``) is an argument
        (docs/design.md §7); the scenario must label its moves by pattern (``time_varying = true``,
        or switching terms).
    observer : Observer, optional
        Add ``mpcq_correct`` and ``mpcq_predict`` with its gain baked in (docs/design.md §9); built
        for this scenario.

    Returns
    -------
    list of Path
        The files written.
    """
    sc = load_scenario(scenario)
    if node_budget is not None and (
        isinstance(node_budget, bool) or not isinstance(node_budget, (int, np.integer)) or node_budget < 1
    ):
        raise MpcqInputError(f"`node_budget` must be an integer >= 1 (or omitted), got {node_budget!r}")
    if node_budget is not None and node_budget > 2**31 - 1:
        raise MpcqInputError(
            f"`node_budget` must be below 2^31 (the C code counts nodes in a long), got {node_budget}"
        )
    if not isinstance(time_varying, bool):
        raise MpcqInputError(f"`time_varying` must be true or false, got {time_varying!r}")
    if time_varying and not sc.pattern_labels:
        raise MpcqInputError(
            f"scenario '{sc.name}' labels its moves by their direction under its own Bd, which a moving "
            "Bd changes: build it with time_varying = true (labels by pattern) to generate --time-varying C"
        )
    if observer is not None and not isinstance(observer, Observer):
        raise MpcqInputError(f"`observer` must be an mpcq Observer, got {type(observer).__name__}")
    if observer is not None and observer.scenario.fingerprint != sc.fingerprint:
        raise MpcqInputError(
            f"the observer was built for scenario '{observer.scenario.name}', not '{sc.name}': build it "
            "for the scenario the C is generated for"
        )
    bk = _bake(sc, horizon)
    budget = int(node_budget or 0)
    N = bk.model.N
    texts = (
        _header(sc, bk, N, budget, time_varying, observer),
        _source(sc, bk, N, time_varying, observer),
        _readme(sc, bk, N, budget, time_varying, observer),
    )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise MpcqInputError(f"`out` {out} exists and is not a folder")
    written = []
    for name, text in zip(FILES, texts, strict=True):
        with atomic_path(out / name) as tmp:
            tmp.write_bytes(text.encode("utf-8"))
        written.append(out / name)
    return written


# ---------------------------------------------------------------------- building and calling it
def _compiler(cc: str | None) -> str:
    path = shutil.which(cc or "cc")
    if path is None:
        raise MpcqInputError(f"no C compiler '{cc or 'cc'}' on PATH; install gcc or clang (or pass cc=)")
    return path


def _run_cc(cmd: list[str]) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")


def compile_shared(
    out_dir: str | Path, *, cc: str | None = None, flags: tuple[str, ...] = STRICT_FLAGS
) -> Path:
    """Build the generated solver in ``out_dir`` with the batch driver into a shared library.

    The library lands in ``out_dir/build/``, named by a hash of the sources and flags, so a
    regenerated solver never reuses a library ``ctypes`` already loaded.

    Returns
    -------
    Path
        The shared library, for :class:`CSolver`.
    """
    out = Path(out_dir)
    compiler = _compiler(cc)
    source = out / "mpcq_solver.c"
    if not source.exists():
        raise MpcqInputError(f"no generated solver in {out} (run mpcq codegen first)")
    driver_text = _template("mpcq_batch.c")
    digest = hashlib.sha256()
    for part in (
        source.read_bytes(),
        (out / "mpcq_solver.h").read_bytes(),
        driver_text.encode(),
        " ".join(flags).encode(),
    ):
        digest.update(part)
    build = out / "build"
    build.mkdir(exist_ok=True)
    driver = build / "mpcq_batch.c"
    if not driver.exists() or driver.read_text(encoding="utf-8") != driver_text:
        with atomic_path(driver) as tmp:
            tmp.write_text(driver_text, encoding="utf-8")
    lib = build / f"libmpcq_{digest.hexdigest()[:12]}.so"
    if not lib.exists():
        with atomic_path(lib) as tmp:
            _run_cc(
                [
                    compiler,
                    *flags,
                    "-fPIC",
                    "-shared",
                    f"-I{out}",
                    "-o",
                    str(tmp),
                    str(source),
                    str(driver),
                    "-lm",
                ]
            )
    return lib


def compile_object(
    out_dir: str | Path, *, cc: str | None = None, flags: tuple[str, ...] = ("-O2", "-std=c99")
) -> Path:
    """``cc -O2 -std=c99 -c mpcq_solver.c`` (the README's build line) into ``out_dir/build/mpcq_solver.o``."""
    out = Path(out_dir)
    compiler = _compiler(cc)
    obj = out / "build" / "mpcq_solver.o"
    obj.parent.mkdir(exist_ok=True)
    with atomic_path(obj) as tmp:
        _run_cc([compiler, *flags, "-c", "-o", str(tmp), str(out / "mpcq_solver.c")])
    return obj


@dataclass(frozen=True)
class CBatch:
    """Results of :meth:`CSolver.batch`: one row per instance."""

    status: np.ndarray  #: (B,) int return codes
    u: np.ndarray  #: (B, N, m) int8
    cost: np.ndarray  #: (B,)
    ns: np.ndarray | None  #: (B,) nanoseconds per solve (timed batches)


def _ptr(arr: np.ndarray | None) -> ctypes.c_void_p | None:
    return None if arr is None else ctypes.c_void_p(arr.ctypes.data)


class CSolver:
    """The generated solver through ``ctypes`` (for tests and benchmarks).

    Parameters
    ----------
    library : path
        A shared library from :func:`compile_shared`.
    scenario : Scenario or str
        The scenario it was generated for (to validate inputs like :class:`mpcq.MPC`).
    """

    def __init__(self, library: str | Path, scenario: Scenario | str) -> None:
        self.scenario = load_scenario(scenario)
        self._lib = ctypes.CDLL(str(library))
        dims = (ctypes.c_int * 9)()
        self._lib.mpcq_dims(dims)
        n, m, p, N, has_xref, budget, moving, estimated, measured = list(dims)
        sc = self.scenario
        self._lib.mpcq_fingerprint.restype = ctypes.c_char_p
        baked = self._lib.mpcq_fingerprint().decode()
        if baked != sc.fingerprint:
            raise MpcqInputError(
                f"{library} was generated for the scenario with fingerprint {baked}, not '{sc.name}' "
                f"({sc.fingerprint}); generate it for this scenario"
            )
        self.n, self.m, self.p, self.N, self.has_xref, self.node_budget = n, m, p, N, bool(has_xref), budget
        self.time_varying = bool(moving)  #: whether ``mpcq_solve_moving`` exists
        self.n_estimated, self.n_measured = estimated, measured  #: the observer's sizes (0: none)
        self.model = HorizonModel(sc, N)
        vp = ctypes.c_void_p
        self._lib.mpcq_solve_general.argtypes = [vp] * 6
        self._lib.mpcq_solve_general.restype = ctypes.c_int
        if self.has_xref:
            self._lib.mpcq_solve.argtypes = [vp] * 5
            self._lib.mpcq_solve.restype = ctypes.c_int
        self._lib.mpcq_batch.argtypes = [ctypes.c_int] + [vp] * 9
        self._lib.mpcq_batch.restype = ctypes.c_int
        if estimated:
            self._lib.mpcq_correct.argtypes = [vp] * 2
            self._lib.mpcq_correct.restype = None
            self._lib.mpcq_predict.argtypes = [vp] * 2
            self._lib.mpcq_predict.restype = None
            self._lib.mpcq_observe_batch.argtypes = [ctypes.c_int] + [vp] * 5
            self._lib.mpcq_observe_batch.restype = None
        if self.time_varying:
            self._lib.mpcq_solve_moving.argtypes = [vp] * 9
            self._lib.mpcq_solve_moving.restype = ctypes.c_int
            self._lib.mpcq_batch_moving.argtypes = [ctypes.c_int] + [vp] * 10
            self._lib.mpcq_batch_moving.restype = ctypes.c_int
        self._u = np.zeros((N, m), dtype=np.int8)
        self._cost = np.zeros(1)
        self._pu, self._pcost = _ptr(self._u), _ptr(self._cost)

    def _mask(self, available: Any) -> np.ndarray | None:
        masks = step_masks(available, self.N, self.m)
        return None if masks is None else np.ascontiguousarray(masks, dtype=np.uint8)

    def solve(self, x_qs: Any, x_ref: Any, available: Any = None) -> tuple[int, np.ndarray, float]:
        """``mpcq_solve``: ``(status, u (N, m) int8, cost)``; ``available`` (m,) or (N, m)."""
        if not self.has_xref:
            raise MpcqInputError(f"scenario '{self.scenario.name}' has no x_ref: use solve_general")
        x = np.ascontiguousarray(as_state(x_qs, self.n, "x_qs"), dtype=float)
        xr = np.ascontiguousarray(as_state(x_ref, self.n, "x_ref"), dtype=float)
        mask = self._mask(available)
        code = self._lib.mpcq_solve(_ptr(x), _ptr(xr), _ptr(mask), self._pu, self._pcost)
        return int(code), self._u.copy(), float(self._cost[0])

    def solve_general(
        self, x_qs: Any, reference: Any, u_prev: Any = None, available: Any = None
    ) -> tuple[int, np.ndarray, float]:
        """``mpcq_solve_general``: ``(status, u, cost)``; inputs validated as :meth:`MPC.solve` does."""
        x = np.ascontiguousarray(as_state(x_qs, self.n, "x_qs"), dtype=float)
        inst = instance(self.model, x, None, reference=reference, u_prev=u_prev)
        ref = np.ascontiguousarray(inst.reference, dtype=float)
        prev = np.ascontiguousarray(inst.u_prev, dtype=np.int8)
        mask = self._mask(available)
        code = self._lib.mpcq_solve_general(_ptr(x), _ptr(ref), _ptr(prev), _ptr(mask), self._pu, self._pcost)
        return int(code), self._u.copy(), float(self._cost[0])

    def correct(self, x_hat: np.ndarray, y: Any) -> np.ndarray:
        """``mpcq_correct`` on a copy of the estimate ``x_hat`` (n_estimated,) with ``y``; the new one."""
        if not self.n_estimated:
            raise MpcqInputError("this library has no observer: generate it with --observer")
        out = np.array(x_hat, dtype=float).reshape(self.n_estimated).copy()
        y = np.ascontiguousarray(np.asarray(y, dtype=float).reshape(self.n_measured))
        self._lib.mpcq_correct(_ptr(out), _ptr(y))
        return out

    def predict(self, x_hat: np.ndarray, u: Any) -> np.ndarray:
        """``mpcq_predict`` on a copy of ``x_hat`` with the applied pattern ``u`` (m,); the prior."""
        if not self.n_estimated:
            raise MpcqInputError("this library has no observer: generate it with --observer")
        out = np.array(x_hat, dtype=float).reshape(self.n_estimated).copy()
        pattern = np.ascontiguousarray(np.asarray(u, dtype=np.int8).reshape(self.m))
        self._lib.mpcq_predict(_ptr(out), _ptr(pattern))
        return out

    def observe_batch(
        self, x_hat: Any, Y: Any, U: Any, *, timed: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The observer alone over a recorded run in one C loop (``mpcq_observe_batch``): from the
        prior ``x_hat`` (n_estimated,), step ``i`` corrects with ``Y[i]`` (p_m,) and predicts with
        the applied ``U[i]`` (m,). Returns the corrected estimates (T, n_estimated) and, with
        ``timed``, each step's nanoseconds for its pair of calls (``clock_gettime``)."""
        if not self.n_estimated:
            raise MpcqInputError("this library has no observer: generate it with --observer")
        Y = np.ascontiguousarray(np.asarray(Y, dtype=float))
        T = len(Y)
        U = np.ascontiguousarray(np.asarray(U, dtype=np.int8))
        if Y.shape != (T, self.n_measured) or U.shape != (T, self.m):
            raise MpcqInputError(
                f"Y must be (T, {self.n_measured}) measurements and U (T, {self.m}) patterns, got "
                f"{Y.shape} and {U.shape}"
            )
        prior = np.array(x_hat, dtype=float).reshape(self.n_estimated).copy()
        out = np.zeros((T, self.n_estimated))
        ns = np.zeros(T, dtype=np.int64) if timed else None
        self._lib.mpcq_observe_batch(T, _ptr(prior), _ptr(Y), _ptr(U), _ptr(out), _ptr(ns))
        return out, ns

    def _stages(self, Ad: Any, Bd: Any, w: Any) -> tuple:
        """Each of ``Ad``, ``Bd``, ``w`` as the validated (N, ...) float stages, or None."""
        if not self.time_varying:
            raise MpcqInputError("this library has no mpcq_solve_moving: generate it with --time-varying")
        sc, N = self.scenario, self.N
        shapes = {"Ad": (sc.n, sc.n), "Bd": (sc.n, sc.m), "w": (sc.n,)}
        return tuple(
            None if value is None else stage_model(value, shapes[name], N, name)
            for name, value in (("Ad", Ad), ("Bd", Bd), ("w", w))
        )

    def solve_moving(
        self,
        x_qs: Any,
        reference: Any,
        u_prev: Any = None,
        available: Any = None,
        *,
        Ad: Any = None,
        Bd: Any = None,
        w: Any = None,
    ) -> tuple[int, np.ndarray, float]:
        """``mpcq_solve_moving``: ``(status, u, cost)`` with this solve's model, each of ``Ad``,
        ``Bd``, ``w`` held or per stage as :meth:`MPC.solve <mpcq.loop.mpc.MPC.solve>` takes it."""
        ad, bd, wv = self._stages(Ad, Bd, w)
        x = np.ascontiguousarray(as_state(x_qs, self.n, "x_qs"), dtype=float)
        inst = instance(self.model, x, None, reference=reference, u_prev=u_prev)
        ref = np.ascontiguousarray(inst.reference, dtype=float)
        prev = np.ascontiguousarray(inst.u_prev, dtype=np.int8)
        mask = self._mask(available)
        code = self._lib.mpcq_solve_moving(
            _ptr(x), _ptr(ref), _ptr(prev), _ptr(mask), _ptr(ad), _ptr(bd), _ptr(wv), self._pu, self._pcost
        )
        return int(code), self._u.copy(), float(self._cost[0])

    def batch_moving(
        self,
        X: Any,
        references: Any,
        u_prev: Any = None,
        *,
        Ad: Any = None,
        Bd: Any = None,
        w: Any = None,
        timed: bool = False,
    ) -> CBatch:
        """``mpcq_batch_moving``: one C loop over instances with their own stages, ``Ad`` (B, N, n, n),
        ``Bd`` (B, N, n, m), ``w`` (B, N, n) (each optional), ``references`` (B, N+1, p), ``u_prev``
        (B, m); no masks."""
        if not self.time_varying:
            raise MpcqInputError("this library has no mpcq_solve_moving: generate it with --time-varying")
        X = np.ascontiguousarray(as_states(X, self.n, "X"), dtype=float)
        B, N, m, n = len(X), self.N, self.m, self.n
        ref = np.ascontiguousarray(references, dtype=float)
        if ref.shape != (B, N + 1, self.p):
            raise MpcqInputError(f"references must have shape ({B}, {N + 1}, {self.p}), got {ref.shape}")
        prev = None if u_prev is None else np.ascontiguousarray(u_prev, dtype=np.int8)
        if prev is not None and prev.shape != (B, m):
            raise MpcqInputError(f"u_prev must have shape ({B}, {m}), got {prev.shape}")
        model = []
        for name, value, shape in (("Ad", Ad, (B, N, n, n)), ("Bd", Bd, (B, N, n, m)), ("w", w, (B, N, n))):
            arr = None if value is None else np.ascontiguousarray(value, dtype=float)
            if arr is not None and arr.shape != shape:
                raise MpcqInputError(f"`{name}` must have shape {shape}, got {arr.shape}")
            if arr is not None and not np.all(np.isfinite(arr)):
                raise MpcqInputError(f"`{name}` contains NaN or infinite entries")
            model.append(arr)
        U = np.zeros((B, N, m), dtype=np.int8)
        cost = np.zeros(B)
        status = np.zeros(B, dtype=np.intc)
        ns = np.zeros(B, dtype=np.int64) if timed else None
        self._lib.mpcq_batch_moving(
            B, _ptr(X), _ptr(ref), _ptr(prev), *(_ptr(a) for a in model), _ptr(U), _ptr(cost), _ptr(status),
            _ptr(ns),
        )  # fmt: skip
        return CBatch(status=status.astype(int), u=U, cost=cost, ns=ns)

    def batch(
        self,
        X: Any,
        Xref: Any = None,
        available: Any = None,
        *,
        references: Any = None,
        u_prev: Any = None,
        timed: bool = False,
    ) -> CBatch:
        """Solve a batch in one C loop (``mpcq_solve`` with ``Xref``, else ``mpcq_solve_general``
        with ``references`` (B, N+1, p) and ``u_prev`` (B, m)); ``available``: (B, m) or
        (B, N, m); ``timed``: time each solve with ``clock_gettime``."""
        X = np.ascontiguousarray(as_states(X, self.n, "X"), dtype=float)
        B, N, m = len(X), self.N, self.m
        xr = ref = prev = None
        if references is None:
            if Xref is None or not self.has_xref:
                raise MpcqInputError("give Xref (and a scenario with a system to emulate) or references")
            xr = np.ascontiguousarray(as_states(Xref, self.n, "Xref"), dtype=float)
        else:
            ref = np.ascontiguousarray(references, dtype=float)
            if ref.shape != (B, N + 1, self.p):
                raise MpcqInputError(f"references must have shape ({B}, {N + 1}, {self.p}), got {ref.shape}")
            if u_prev is not None:
                prev = np.ascontiguousarray(u_prev, dtype=np.int8)
                if prev.shape != (B, m):
                    raise MpcqInputError(f"u_prev must have shape ({B}, {m}), got {prev.shape}")
        mask = None
        if available is not None:
            arr = np.asarray(available).astype(bool)
            if arr.shape == (B, m):
                arr = np.repeat(arr[:, None, :], N, axis=1)
            if arr.shape != (B, N, m):
                raise MpcqInputError(
                    f"available must have shape ({B}, {m}) or ({B}, {N}, {m}), got {arr.shape}"
                )
            mask = np.ascontiguousarray(arr, dtype=np.uint8)
        U = np.zeros((B, N, m), dtype=np.int8)
        cost = np.zeros(B)
        status = np.zeros(B, dtype=np.intc)
        ns = np.zeros(B, dtype=np.int64) if timed else None
        self._lib.mpcq_batch(
            B,
            _ptr(X),
            _ptr(xr),
            _ptr(ref),
            _ptr(prev),
            _ptr(mask),
            _ptr(U),
            _ptr(cost),
            _ptr(status),
            _ptr(ns),
        )
        return CBatch(status=status.astype(int), u=U, cost=cost, ns=ns)
