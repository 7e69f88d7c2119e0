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
import hashlib
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpcq import __version__
from mpcq.common.checks import as_state, as_states, step_masks
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.core.alphabet import all_patterns, pattern_codes
from mpcq.core.horizon import HorizonModel, instance
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario
from mpcq.solvers.general import transition_costs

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


def _define(name: str, value: Any, doc: str) -> str:
    return f"#define {name} {value} /* {doc} */"


# ---------------------------------------------------------------------- what is baked
@dataclass(frozen=True)
class _Baked:
    """Every table of the generated solver, from the scenario and horizon."""

    model: HorizonModel
    patterns: np.ndarray  #: (NP, m) int8, canonical order (row = pattern index)
    pattern_cost: np.ndarray  #: (NP,) uᵀRu
    support: np.ndarray  #: (NP,) bit i set where u_i != 0
    label_start: np.ndarray  #: (K+1,) patterns of label k: label_patterns[start[k]:start[k+1]]
    label_patterns: np.ndarray  #: (NP,) pattern indices grouped by label, ascending within a label
    directions: np.ndarray  #: (K, n)
    dSd: np.ndarray  #: (N, K) dᵀ S_{j+1} d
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
    S = model.output_riccati[0]
    D = np.broadcast_to(full.directions, (N, K, sc.n))
    # the same expression as the general solver's pack, so the bound terms are the same numbers
    dSd = np.einsum("jka,jab,jkb->jk", D, S[1:], D)
    trans = None
    if sc.switching:
        trans = transition_costs(model, full.patterns, full.patterns)
    return _Baked(
        model=model,
        patterns=pats,
        pattern_cost=np.asarray(full._pattern_cost, float),
        support=support,
        label_start=start,
        label_patterns=grouped,
        directions=np.asarray(full.directions, float),
        dSd=dSd,
        full_patterns=full_idx,
        full_costs=np.asarray(full.costs, float),
        level_index=index,
        radix=radix,
        low=low,
        trans=trans,
    )


def _safe(text: str) -> str:
    """Text for a C comment (no comment terminators, printable ASCII)."""
    return "".join(ch if 32 <= ord(ch) < 127 else "?" for ch in text).replace("*/", "* /")


def _header(sc: Scenario, bk: _Baked, N: int, budget: int) -> str:
    n, m, p, K = sc.n, sc.m, sc.p, len(bk.directions)
    has_xref = 0 if sc.tracking else 1
    lines = [
        "/* mpcq_solver.h: the exact finite-control-set MPC of one scenario and horizon, in C99.",
        f" * Generated by mpcq {__version__} (mpcq codegen) for scenario '{_safe(sc.name)}',",
        f" * fingerprint {sc.fingerprint}, horizon N = {N}. Do not edit: regenerate instead.",
        " *",
        " * Minimises (DESIGN.md sections 1 and 5)",
        " *   J = sum_{j<N} [ (y_j-r_j)'Q(y_j-r_j) + u_j'R u_j + du_j'S du_j + s1'|du_j| ]",
        " *       + (y_N-r_N)'P(y_N-r_N)",
        " *   x_0 = x_qs, x_{j+1} = Ad x_j + Bd u_j + w, y_j = C x_j, du_j = u_j - u_{j-1}, u_{-1} = u_prev,",
        " * over integer patterns u_j (each channel in its level set, |du_j,i| <= max_step_i, channels",
        " * dropped by the mask at 0), exactly, by branch and bound with the LQ cost-to-go bound. The",
        " * answer is the lexicographically smallest optimal label sequence within 1e-9 (1 + |J*|): the",
        " * canonical answer of mpcq's 'exact' solver. The j = 0 state term is included in the cost.",
        " *",
        " * Arrays are row-major doubles / signed chars; no allocation, no recursion, libm only,",
        " * reentrant (all state on the stack, see README.md for its size). Inputs must be finite.",
        " */",
        "#ifndef MPCQ_SOLVER_H",
        "#define MPCQ_SOLVER_H",
        "",
        _define("MPCQ_N_STATES", n, "n: length of x_qs (and x_ref)"),
        _define("MPCQ_N_INPUTS", m, "m: channels per step"),
        _define("MPCQ_N_OUTPUTS", p, "p: outputs y = C x"),
        _define("MPCQ_HORIZON", N, "N: steps in the horizon; u has N*m entries"),
        _define("MPCQ_N_LABELS", K, "labels per step (directions, or patterns with switching terms)"),
        _define("MPCQ_NODE_BUDGET", budget, "search nodes per solve before status 1; 0: no budget"),
        _define("MPCQ_HAS_XREF", has_xref, "1: mpcq_solve exists (the scenario has a system to emulate)"),
        _define("MPCQ_FINGERPRINT", f'"{sc.fingerprint}"', "Scenario.fingerprint of the baked scenario"),
        "",
        "/* Return codes. */",
        _define("MPCQ_OPTIMAL", OPTIMAL, "proven optimal: u is the canonical optimum, cost is J*"),
        _define(
            "MPCQ_BUDGET",
            BUDGET,
            "the node budget stopped the search: u is the best sequence found (feasible), cost >= J*",
        ),
        _define(
            "MPCQ_INFEASIBLE", INFEASIBLE, "step limits and the mask admit no sequence: u = 0, cost = +inf"
        ),
        _define(
            "MPCQ_BAD_INPUT", BAD_INPUT, "u_prev has an entry outside its channel's level set: nothing solved"
        ),
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
        "",
    ]
    if has_xref:
        lines += [
            "/* The paper's call (DESIGN.md section 7): reference r_j = C Phi^j x_ref, u_prev = 0.",
            " *   x_qs      [MPCQ_N_STATES]  the quantised state",
            " *   x_ref     [MPCQ_N_STATES]  the state of the system to emulate",
            " *   available [MPCQ_HORIZON * MPCQ_N_INPUTS] or NULL: per-step channel masks, row-major,",
            " *             nonzero = available (a dropped channel is 0); NULL = every channel",
            " *   u         [MPCQ_HORIZON * MPCQ_N_INPUTS] out: the pattern sequence, row-major;",
            " *             apply u[0..m-1]",
            " *   cost      out: J of u (+inf when infeasible)",
            " * Returns MPCQ_OPTIMAL, MPCQ_BUDGET or MPCQ_INFEASIBLE (the last only with step limits). */",
            "int mpcq_solve(const double *x_qs, const double *x_ref, const unsigned char *available,",
            "               signed char *u, double *cost);",
            "",
        ]
    lines += [
        "/* The general class (DESIGN.md section 5): a given output reference and previous pattern.",
        " *   x_qs      [MPCQ_N_STATES]  the state",
        " *   reference [(MPCQ_HORIZON + 1) * MPCQ_N_OUTPUTS]  r_0 .. r_N, row-major",
        " *   u_prev    [MPCQ_N_INPUTS] or NULL (= 0): the pattern applied before this step",
        " *   available [MPCQ_HORIZON * MPCQ_N_INPUTS] or NULL: per-step channel masks, row-major,",
        " *             nonzero = available (a dropped channel is 0); NULL = every channel",
        " *   u         [MPCQ_HORIZON * MPCQ_N_INPUTS] out: the pattern sequence, row-major",
        " *   cost      out: J of u (+inf when infeasible)",
        " * The scenario's constant affine term w is baked in; a per-solve disturbance preview",
        " * (MPC.solve's disturbance=) is not supported.",
        " * Returns MPCQ_OPTIMAL, MPCQ_BUDGET, MPCQ_INFEASIBLE or MPCQ_BAD_INPUT. */",
        "int mpcq_solve_general(const double *x_qs, const double *reference, const signed char *u_prev,",
        "                       const unsigned char *available, signed char *u, double *cost);",
        "",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "",
        "#endif /* MPCQ_SOLVER_H */",
        "",
    ]
    return "\n".join(lines)


def _tables(sc: Scenario, bk: _Baked) -> str:
    """The ``static const`` tables of the source."""
    model = bk.model
    S, T, Kc, L = model.output_riccati
    K = len(bk.directions)
    out = [
        f"#define NPAT {len(bk.patterns)} /* activation patterns */",
        f"#define SWITCHING {1 if sc.switching else 0}",
        f"#define LEVEL_LOW ({bk.low})",
        f"#define LEVEL_SPAN {bk.level_index.shape[1]}",
        "",
        "/* dynamics and weights */",
        f"static const double AD[NX][NX] = {_array(sc.Ad)};",
        f"static const double CM[NY][NX] = {_array(sc.Cmat)};",
        f"static const double QW[NY][NY] = {_array(sc.Q)};",
        f"static const double PW[NY][NY] = {_array(sc.P)};",
        f"static const double WA[NX] = {_array(sc.wvec)};",
        "/* unconstrained LQ cost-to-go (HorizonModel.output_riccati): S_j, T_j, K_j, L_j */",
        f"static const double SR[NH + 1][NX][NX] = {_array(S)};",
        f"static const double TR[NH][NX][NX] = {_array(T)};",
        f"static const double KR[NH][NX][NX] = {_array(Kc)};",
        f"static const double LR[NH][NX][NX] = {_array(L)};",
        "/* the labels: direction Bd u and d'S_{j+1}d per step */",
        f"static const double DIR[NL][NX] = {_array(bk.directions)};",
        f"static const double DSD[NH][NL] = {_array(bk.dSd)};",
        "/* every pattern (canonical order), its cost u'Ru and its support (bit i: u_i != 0) */",
        f"static const signed char PAT[NPAT][NU] = {_array(bk.patterns, _int, per_line=16)};",
        f"static const double PCOST[NPAT] = {_array(bk.pattern_cost)};",
        f"static const unsigned long PSUP[NPAT] = {_array(bk.support, _ulong, per_line=12)};",
        "/* the patterns of label k are LPAT[LSTART[k]] .. LPAT[LSTART[k+1]-1], ascending */",
        f"static const int LSTART[NL + 1] = {_array(bk.label_start, _int, per_line=16)};",
        f"static const int LPAT[NPAT] = {_array(bk.label_patterns, _int, per_line=16)};",
        "/* pattern index of u_prev: sum_i LVL[i][u_i - LEVEL_LOW] * RADIX[i] (-1: not a level) */",
        f"static const int LVL[NU][LEVEL_SPAN] = {_array(bk.level_index, _int, per_line=16)};",
        f"static const int RADIX[NU] = {_array(bk.radix, _int, per_line=16)};",
        "/* the unmasked alphabet */",
        "static const mpcq_table FULL = {",
        f"    NL,\n    {_array(np.arange(K), _int, per_line=16, indent=8)},",
        f"    {_array(bk.full_patterns, _int, per_line=16, indent=8)},",
        f"    {_array(bk.full_costs, indent=8)}",
        "};",
    ]
    if bk.trans is not None:
        out += [
            "/* switching effort du'S du + s1'|du| between labels (INFINITY: a step limit forbids it) */",
            f"static const double TRANS[NL][NL] = {_array(bk.trans)};",
        ]
    if not sc.tracking:
        out += [
            "/* Phi^j, j = 0..N: r_j = C Phi^j x_ref */",
            f"static const double PHIP[NH + 1][NX][NX] = {_array(model.phi_powers)};",
        ]
    return "\n".join(out)


_ENGINE_TOP = r"""#include <math.h>
#include <string.h>

#include "mpcq_solver.h"

#define NX MPCQ_N_STATES
#define NU MPCQ_N_INPUTS
#define NY MPCQ_N_OUTPUTS
#define NH MPCQ_HORIZON
#define NL MPCQ_N_LABELS

/* The labels available at one step: full label, pattern index and its cost, in label order. */
typedef struct {
    int cnt;
    int lab[NL];
    int pat[NL];
    double dcost[NL];
} mpcq_table;
"""

_ENGINE = r"""
/* The search state: one node per depth (depth-first, iterative). */
typedef struct {
    const mpcq_table *tab[NH];
    double ref[NH + 1][NY];
    double sv[NH + 1][NX]; /* V_j(x) = x'S_j x + 2 sv_j'x + sc_j, the admissible tail bound */
    double sc[NH + 1];
    double xs[NH + 1][NX];
    double acc[NH + 1];
    double base[NH];
    double vals[NH][NL]; /* the kept children of each depth: bound and position (order) */
    int order[NH][NL];
    int kept[NH];
    int nxt[NH];
    int seq[NH];
    int best[NH];
    int prev;
    int pass;
    int found;
    int depth;
    long nodes;
    double limit;    /* pass 0: the incumbent's cost; pass 1: J* + tolerance */
    double best_cost;
    double min_cut;  /* pass 0: least value of anything cut or displaced */
} mpcq_work;

/* The label set of one step under a channel mask, as Scenario.alphabet(mask) builds it: each
 * direction with an available pattern, with its cheapest available one (ties within 1e-12
 * relative: the smallest pattern index). */
static void build_table(const unsigned char *row, mpcq_table *t)
{
    unsigned long avail = 0ul;
    int i, k, r, cnt = 0;
    for (i = 0; i < NU; i++) {
        if (row[i]) {
            avail |= 1ul << i;
        }
    }
    for (k = 0; k < NL; k++) {
        double lowest = 0.0;
        int any = 0;
        for (r = LSTART[k]; r < LSTART[k + 1]; r++) {
            int q = LPAT[r];
            if ((PSUP[q] & ~avail) == 0ul && (!any || PCOST[q] < lowest)) {
                lowest = PCOST[q];
                any = 1;
            }
        }
        if (!any) {
            continue;
        }
        for (r = LSTART[k]; r < LSTART[k + 1]; r++) {
            int q = LPAT[r];
            if ((PSUP[q] & ~avail) == 0ul && PCOST[q] <= lowest + 1e-12 * (1.0 + fabs(lowest))) {
                t->lab[cnt] = k;
                t->pat[cnt] = q;
                t->dcost[cnt] = PCOST[q];
                cnt++;
                break;
            }
        }
    }
    t->cnt = cnt;
}

static int all_available(const unsigned char *row)
{
    int i;
    for (i = 0; i < NU; i++) {
        if (!row[i]) {
            return 0;
        }
    }
    return 1;
}

/* The affine part (sv, sc) of the tail bound for this solve's reference and w. */
static void prepare(mpcq_work *w)
{
    double pr[NY], t[NX], inner[NX], qr[NY];
    double acc, quad, row, cprime, gtg, gt, rqr, cn;
    int a, b, j;
    for (a = 0; a < NY; a++) {
        pr[a] = 0.0;
        for (b = 0; b < NY; b++) {
            pr[a] += PW[a][b] * w->ref[NH][b];
        }
    }
    for (a = 0; a < NX; a++) {
        acc = 0.0;
        for (b = 0; b < NY; b++) {
            acc -= CM[b][a] * pr[b];
        }
        w->sv[NH][a] = acc;
    }
    cn = 0.0;
    for (a = 0; a < NY; a++) {
        cn += w->ref[NH][a] * pr[a];
    }
    w->sc[NH] = cn;
    for (j = NH - 1; j >= 0; j--) {
        for (a = 0; a < NX; a++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += KR[j][a][b] * w->sv[j + 1][b];
            }
            t[a] = acc;
        }
        quad = 0.0;
        for (a = 0; a < NX; a++) {
            row = 0.0;
            for (b = 0; b < NX; b++) {
                row += LR[j][a][b] * w->sv[j + 1][b];
            }
            quad += w->sv[j + 1][a] * row;
        }
        cprime = w->sc[j + 1] - quad;
        gtg = 0.0;
        gt = 0.0;
        for (a = 0; a < NX; a++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += TR[j][a][b] * WA[b];
            }
            inner[a] = acc + t[a];
            gtg += WA[a] * acc;
            gt += WA[a] * t[a];
        }
        for (a = 0; a < NY; a++) {
            acc = 0.0;
            for (b = 0; b < NY; b++) {
                acc += QW[a][b] * w->ref[j][b];
            }
            qr[a] = acc;
        }
        rqr = 0.0;
        for (a = 0; a < NY; a++) {
            rqr += w->ref[j][a] * qr[a];
        }
        for (a = 0; a < NX; a++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += AD[b][a] * inner[b];
            }
            for (b = 0; b < NY; b++) {
                acc -= CM[b][a] * qr[b];
            }
            w->sv[j][a] = acc;
        }
        w->sc[j] = rqr + gtg + 2.0 * gt + cprime;
    }
}

/* Bound the children of the node at depth d, in label order, dropping those that cannot beat the
 * incumbent (pass 0) or the limit (pass 1). Pass 0 visits them in bound order by selecting the
 * least remaining one at each visit (few are visited before a cut, so this beats sorting). */
static void expand(mpcq_work *w, int d)
{
    const mpcq_table *t = w->tab[d];
    double e[NY], y[NX], sy[NX];
    double st = 0.0, base, vy, acc, row, lin, stage, bound, limit, min_cut;
    double *vals;
    int *order;
    int a, b, k, pass, leaves, kept = 0;
#if SWITCHING
    int from = d == 0 ? w->prev : w->tab[d - 1]->lab[w->seq[d - 1]];
#endif
    for (a = 0; a < NY; a++) {
        acc = -w->ref[d][a];
        for (b = 0; b < NX; b++) {
            acc += CM[a][b] * w->xs[d][b];
        }
        e[a] = acc;
    }
    for (a = 0; a < NY; a++) {
        row = 0.0;
        for (b = 0; b < NY; b++) {
            row += QW[a][b] * e[b];
        }
        st += e[a] * row;
    }
    base = w->acc[d] + st;
    for (a = 0; a < NX; a++) {
        acc = WA[a];
        for (b = 0; b < NX; b++) {
            acc += AD[a][b] * w->xs[d][b];
        }
        y[a] = acc;
    }
    vy = w->sc[d + 1];
    for (a = 0; a < NX; a++) {
        row = 0.0;
        for (b = 0; b < NX; b++) {
            row += SR[d + 1][a][b] * y[b];
        }
        sy[a] = row + w->sv[d + 1][a];
        vy += y[a] * (row + 2.0 * w->sv[d + 1][a]);
    }
    /* locals, so that the stores below (which could alias them) do not force reloads */
    limit = w->limit;
    min_cut = w->min_cut;
    pass = w->pass;
    leaves = pass == 0 && d == NH - 1;
    vals = w->vals[d];
    order = w->order[d];
    for (k = 0; k < t->cnt; k++) {
        int lab = t->lab[k];
        stage = t->dcost[k];
#if SWITCHING
        stage += TRANS[from][lab];
        if (!(stage < INFINITY)) {
            continue;
        }
#endif
        lin = 0.0;
        for (a = 0; a < NX; a++) {
            lin += DIR[lab][a] * sy[a];
        }
        bound = base + stage + vy + 2.0 * lin + DSD[d][lab];
        if (pass == 0) {
            if (bound >= limit) {
                if (bound < min_cut) {
                    min_cut = bound;
                }
                continue;
            }
        } else if (bound > limit) {
            continue;
        }
        if (leaves) {
            /* pass 0 at the last step: only the least leaf can become the incumbent, every other
             * one would be cut right after it (so it is recorded as cut now) */
            if (kept == 0 || bound < vals[0]) {
                if (kept && vals[0] < min_cut) {
                    min_cut = vals[0];
                }
                vals[0] = bound;
                order[0] = k;
                kept = 1;
            } else if (bound < min_cut) {
                min_cut = bound;
            }
            continue;
        }
        vals[kept] = bound;
        order[kept] = k;
        kept++;
    }
    w->min_cut = min_cut;
    w->nxt[d] = 0;
    w->kept[d] = kept;
    w->base[d] = base;
}

/* Depth-first search, both passes; returns 1 when it ended, 0 when the node budget stopped it. */
static int search(mpcq_work *w)
{
    int d, k, a, b, j;
    double bound, stage, acc;
    for (;;) {
        d = w->depth;
        if (d < 0) {
            if (w->pass == 0 && w->found) {
                double limit = w->best_cost + 1e-9 * (1.0 + fabs(w->best_cost));
                if (!(w->min_cut <= limit)) {
                    return 1; /* nothing else within the tolerance: pass 1 would return the same */
                }
                w->pass = 1;
                w->limit = limit;
                w->depth = 0;
                expand(w, 0);
                continue;
            }
            return 1;
        }
        if (w->nxt[d] >= w->kept[d]) {
            w->depth = d - 1;
            continue;
        }
        if (w->pass == 0) { /* the least remaining bound (ties: the smaller label) to slot nxt */
            int r, slot = w->nxt[d], pick = slot, end = w->kept[d];
            int *order = w->order[d];
            double *vals = w->vals[d];
            double vp = vals[slot];
            int kp = order[slot];
            for (r = slot + 1; r < end; r++) {
                double v = vals[r];
                if (v < vp || (v == vp && order[r] < kp)) {
                    pick = r;
                    vp = v;
                    kp = order[r];
                }
            }
            vals[pick] = vals[slot];
            order[pick] = order[slot];
            vals[slot] = vp;
            order[slot] = kp;
        }
        k = w->order[d][w->nxt[d]];
        bound = w->vals[d][w->nxt[d]];
        w->nxt[d]++;
        if (w->pass == 0) {
            if (bound >= w->limit) { /* children are in bound order: the rest cannot do better */
                if (bound < w->min_cut) {
                    w->min_cut = bound;
                }
                w->depth = d - 1;
                continue;
            }
        } else if (bound > w->limit) {
            continue;
        }
#if MPCQ_NODE_BUDGET > 0
        if (w->found && w->nodes >= MPCQ_NODE_BUDGET) {
            return 0;
        }
#endif
        w->nodes++;
        w->seq[d] = k;
        if (d >= NH - 1) { /* a leaf: its bound is its cost (>=: lets the compiler see d + 1 < NH below) */
            for (j = 0; j < NH; j++) {
                w->best[j] = w->seq[j];
            }
            if (w->pass == 1) {
                w->best_cost = bound;
                return 1;
            }
            if (w->found && w->best_cost < w->min_cut) {
                w->min_cut = w->best_cost;
            }
            w->best_cost = bound;
            w->limit = bound;
            w->found = 1;
            continue;
        }
        stage = w->tab[d]->dcost[k];
#if SWITCHING
        stage += TRANS[d == 0 ? w->prev : w->tab[d - 1]->lab[w->seq[d - 1]]][w->tab[d]->lab[k]];
#endif
        w->acc[d + 1] = w->base[d] + stage;
        for (a = 0; a < NX; a++) {
            acc = WA[a] + DIR[w->tab[d]->lab[k]][a];
            for (b = 0; b < NX; b++) {
                acc += AD[a][b] * w->xs[d][b];
            }
            w->xs[d + 1][a] = acc;
        }
        expand(w, d + 1);
        w->depth = d + 1;
    }
}

/* One solve from a filled w->ref and w->prev. */
static int solve(mpcq_work *w, const double *x_qs, const unsigned char *available, signed char *u,
                 double *cost)
{
    mpcq_table tabs[NH];
    int a, i, j, done;
    for (j = 0; j < NH; j++) {
        const unsigned char *row = available ? available + j * NU : 0;
        if (!row || all_available(row)) {
            w->tab[j] = &FULL;
        } else if (j > 0 && w->tab[j - 1] != &FULL && memcmp(row, row - NU, NU) == 0) {
            w->tab[j] = w->tab[j - 1];
        } else {
            build_table(row, &tabs[j]);
            w->tab[j] = &tabs[j];
        }
    }
    prepare(w);
    for (a = 0; a < NX; a++) {
        w->xs[0][a] = x_qs[a];
    }
    w->acc[0] = 0.0;
    w->depth = 0;
    w->nodes = 0;
    w->pass = 0;
    w->found = 0;
    w->limit = INFINITY;
    w->best_cost = INFINITY;
    w->min_cut = INFINITY;
    expand(w, 0);
    done = search(w);
    if (!w->found) {
        memset(u, 0, NH * NU);
        *cost = INFINITY;
        return MPCQ_INFEASIBLE;
    }
    for (j = 0; j < NH; j++) {
        const signed char *pat = PAT[w->tab[j]->pat[w->best[j]]];
        for (i = 0; i < NU; i++) {
            u[j * NU + i] = pat[i];
        }
    }
    *cost = w->best_cost;
    return done ? MPCQ_OPTIMAL : MPCQ_BUDGET;
}

int mpcq_solve_general(const double *x_qs, const double *reference, const signed char *u_prev,
                       const unsigned char *available, signed char *u, double *cost)
{
    mpcq_work w;
    int i, j, code = 0;
    for (i = 0; i < NU; i++) {
        int v = u_prev ? u_prev[i] - LEVEL_LOW : -LEVEL_LOW;
        if (v < 0 || v >= LEVEL_SPAN || LVL[i][v] < 0) {
            return MPCQ_BAD_INPUT;
        }
        code += LVL[i][v] * RADIX[i];
    }
    w.prev = code;
    for (j = 0; j <= NH; j++) {
        for (i = 0; i < NY; i++) {
            w.ref[j][i] = reference[j * NY + i];
        }
    }
    return solve(&w, x_qs, available, u, cost);
}
"""

_ENGINE_XREF = r"""
int mpcq_solve(const double *x_qs, const double *x_ref, const unsigned char *available,
               signed char *u, double *cost)
{
    mpcq_work w;
    double rho[NX], acc;
    int i, j, b, code = 0;
    for (i = 0; i < NU; i++) {
        code += LVL[i][-LEVEL_LOW] * RADIX[i]; /* u_prev = 0 */
    }
    w.prev = code;
    for (j = 0; j <= NH; j++) {
        for (i = 0; i < NX; i++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += PHIP[j][i][b] * x_ref[b];
            }
            rho[i] = acc;
        }
        for (i = 0; i < NY; i++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += rho[b] * CM[i][b];
            }
            w.ref[j][i] = acc;
        }
    }
    return solve(&w, x_qs, available, u, cost);
}
"""


def _source(sc: Scenario, bk: _Baked, N: int) -> str:
    head = (
        f"/* mpcq_solver.c: generated by mpcq {__version__} (mpcq codegen) for scenario "
        f"'{_safe(sc.name)}', fingerprint {sc.fingerprint}, horizon N = {N}. See mpcq_solver.h. */\n"
    )
    parts = [head, _ENGINE_TOP, _tables(sc, bk), _ENGINE]
    if not sc.tracking:
        parts.append(_ENGINE_XREF)
    return "\n".join(parts)


def _stack_bytes(sc: Scenario, N: int, K: int) -> int:
    """Stack use of one solve: the search state, the masked label tables and (a bound on) the
    locals of the call chain (gcc -fstack-usage agrees within a few percent)."""
    n, p = sc.n, sc.p
    work = N * (8 + 8 + 12 * K + 16) + (N + 1) * (8 * p + 16 * n + 16) + 64
    tables = N * (4 + 16 * K)
    return work + tables + 1024


def _readme(sc: Scenario, bk: _Baked, N: int, budget: int) -> str:
    K = len(bk.directions)
    general_only = sc.tracking
    lines = [
        f"# mpcq_solver: exact MPC of `{sc.name}` at horizon N = {N}",
        "",
        f"Generated by mpcq {__version__} with `mpcq codegen --scenario {sc.name} --horizon {N}"
        + (f" --node-budget {budget}`" if budget else "`")
        + f"; scenario fingerprint `{sc.fingerprint}` (a hash of its matrices, weights and sample time:",
        "regenerate when it changes). The same scenario and horizon always give byte-identical files.",
        "",
        "## What it solves",
        "",
        "The finite-control-set MPC of docs/design.md §1/§5, exactly:",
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
        "cost-to-go as its bound; it returns the lexicographically smallest optimal label sequence",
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
        f"One solve uses at most about {_stack_bytes(sc, N, K):,} bytes of stack.",
        "",
    ]
    return "\n".join(lines)


def generate_c(
    scenario: Scenario | str, horizon: int, out_dir: str | Path, *, node_budget: int | None = None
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

    Returns
    -------
    list of Path
        The files written.
    """
    sc = load_scenario(scenario)
    if node_budget is not None and (
        isinstance(node_budget, bool) or not isinstance(node_budget, (int, np.integer)) or node_budget < 1
    ):
        raise MpcqInputError(f"--node-budget must be an integer >= 1 (or omitted), got {node_budget!r}")
    if node_budget is not None and node_budget > 2**31 - 1:
        raise MpcqInputError(
            f"--node-budget must be below 2^31 (the C code counts nodes in a long), got {node_budget}"
        )
    bk = _bake(sc, horizon)
    budget = int(node_budget or 0)
    N = bk.model.N
    texts = (_header(sc, bk, N, budget), _source(sc, bk, N), _readme(sc, bk, N, budget))
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise MpcqInputError(f"--out {out} exists and is not a folder")
    written = []
    for name, text in zip(FILES, texts, strict=True):
        with atomic_path(out / name) as tmp:
            tmp.write_bytes(text.encode("utf-8"))
        written.append(out / name)
    return written


# ---------------------------------------------------------------------- building and calling it
_DRIVER = r"""/* mpcq_batch.c: batch and timing loops over the generated solver (for mpcq.deploy.codegen) */
#define _POSIX_C_SOURCE 199309L
#include <stddef.h>
#include <time.h>

#include "mpcq_solver.h"

void mpcq_dims(int *out);
const char *mpcq_fingerprint(void);
int mpcq_batch(int count, const double *x, const double *x_ref, const double *reference,
               const signed char *u_prev, const unsigned char *available, signed char *u,
               double *cost, int *status, long long *ns);

void mpcq_dims(int *out)
{
    out[0] = MPCQ_N_STATES;
    out[1] = MPCQ_N_INPUTS;
    out[2] = MPCQ_N_OUTPUTS;
    out[3] = MPCQ_HORIZON;
    out[4] = MPCQ_HAS_XREF;
    out[5] = MPCQ_NODE_BUDGET;
}

const char *mpcq_fingerprint(void)
{
    return MPCQ_FINGERPRINT;
}

static long long now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + (long long)t.tv_nsec;
}

/* count solves: with x_ref (mpcq_solve) when reference is NULL, else mpcq_solve_general; ns[i]
 * (when not NULL) is the time of solve i. available: count * N * m bytes or NULL. */
int mpcq_batch(int count, const double *x, const double *x_ref, const double *reference,
               const signed char *u_prev, const unsigned char *available, signed char *u,
               double *cost, int *status, long long *ns)
{
    const int nu = MPCQ_HORIZON * MPCQ_N_INPUTS;
    int i;
    for (i = 0; i < count; i++) {
        const unsigned char *mask = available ? available + (size_t)i * nu : NULL;
        long long t0 = ns ? now_ns() : 0;
        if (reference) {
            status[i] = mpcq_solve_general(x + (size_t)i * MPCQ_N_STATES,
                                           reference + (size_t)i * (MPCQ_HORIZON + 1) * MPCQ_N_OUTPUTS,
                                           u_prev ? u_prev + (size_t)i * MPCQ_N_INPUTS : NULL, mask,
                                           u + (size_t)i * nu, cost + i);
        } else {
#if MPCQ_HAS_XREF
            status[i] = mpcq_solve(x + (size_t)i * MPCQ_N_STATES, x_ref + (size_t)i * MPCQ_N_STATES, mask,
                                   u + (size_t)i * nu, cost + i);
#else
            (void)x_ref;
            return -1;
#endif
        }
        if (ns) {
            ns[i] = now_ns() - t0;
        }
    }
    return 0;
}
"""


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
    digest = hashlib.sha256()
    for part in (
        source.read_bytes(),
        (out / "mpcq_solver.h").read_bytes(),
        _DRIVER.encode(),
        " ".join(flags).encode(),
    ):
        digest.update(part)
    build = out / "build"
    build.mkdir(exist_ok=True)
    driver = build / "mpcq_batch.c"
    if not driver.exists() or driver.read_text() != _DRIVER:
        with atomic_path(driver) as tmp:
            tmp.write_text(_DRIVER)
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
        dims = (ctypes.c_int * 6)()
        self._lib.mpcq_dims(dims)
        n, m, p, N, has_xref, budget = list(dims)
        sc = self.scenario
        self._lib.mpcq_fingerprint.restype = ctypes.c_char_p
        baked = self._lib.mpcq_fingerprint().decode()
        if baked != sc.fingerprint:
            raise MpcqInputError(
                f"{library} was generated for the scenario with fingerprint {baked}, not '{sc.name}' "
                f"({sc.fingerprint}); generate it for this scenario"
            )
        self.n, self.m, self.p, self.N, self.has_xref, self.node_budget = n, m, p, N, bool(has_xref), budget
        self.model = HorizonModel(sc, N)
        vp = ctypes.c_void_p
        self._lib.mpcq_solve_general.argtypes = [vp] * 6
        self._lib.mpcq_solve_general.restype = ctypes.c_int
        if self.has_xref:
            self._lib.mpcq_solve.argtypes = [vp] * 5
            self._lib.mpcq_solve.restype = ctypes.c_int
        self._lib.mpcq_batch.argtypes = [ctypes.c_int] + [vp] * 9
        self._lib.mpcq_batch.restype = ctypes.c_int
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
