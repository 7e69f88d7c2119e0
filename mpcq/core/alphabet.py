"""The direction alphabet: the distinct one-step moves ``Bd u`` over all activation patterns.

docs/design.md §1: directions are deduplicated with a 1e-9 tolerance, each paired with its cheapest
pattern (least ``uᵀRu``; ties go to the lexicographically smallest pattern, ``-1 < 0 < 1``), and put
in lexicographic ascending order of their components. Labels are indices in that order, so they are
the same on every machine. Under a channel mask the alphabet is the subset reachable with the
available channels, each direction with its cheapest *available* pattern; it keeps the labels of
the full alphabet (``labels``) so a label means the same direction with or without dropout.

Examples
--------
>>> import mpcq
>>> al = mpcq.load_scenario("paper").alphabet()
>>> len(al), int(al.zero_label)
(25, 12)
>>> al.patterns[al.label_of_pattern([1, 0, 0, 0])].tolist()   # cheapest pattern of direction (h, 0)
[0, 0, -1, 0]
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpcq.common.errors import AlphabetTooLargeError, MpcqInputError

__all__ = [
    "COST_TIE_RTOL",
    "DIRECTION_TOL",
    "MAX_ENUMERATED_CHANNELS",
    "MAX_PATTERNS",
    "TERNARY",
    "Alphabet",
    "all_patterns",
    "pattern_codes",
    "pattern_count",
]

#: Two directions closer than this (in every component) are the same direction.
DIRECTION_TOL = 1e-9
#: Patterns whose costs differ by less than this (relative) tie on cost.
COST_TIE_RTOL = 1e-12
#: Enumerating 3^m patterns is refused beyond this many channels.
MAX_ENUMERATED_CHANNELS = 13
#: Enumerating patterns is refused beyond this many (3^13, whatever the level sets).
MAX_PATTERNS = 3**MAX_ENUMERATED_CHANNELS
#: The paper's level set.
TERNARY = (-1, 0, 1)


def pattern_count(levels: tuple[tuple[int, ...], ...]) -> int:
    """How many patterns the per-channel level sets give (``3^m`` for ternary channels)."""
    return math.prod(len(lv) for lv in levels)


def all_patterns(m: int, levels: tuple[tuple[int, ...], ...] | None = None) -> np.ndarray:
    """All activation patterns in lexicographic ascending order (over the levels), as int8 rows:
    ``3^m`` ternary ones by default, else the product of the per-channel ``levels``."""
    levels = levels or (TERNARY,) * m
    count = pattern_count(levels)
    if count > MAX_PATTERNS:
        what = f"3^{m} = {count:,}" if all(lv == TERNARY for lv in levels) else f"{count:,}"
        raise AlphabetTooLargeError(
            f"m={m} channels give {what} activation patterns, too many to enumerate "
            f"(limit {MAX_PATTERNS:,}, m <= {MAX_ENUMERATED_CHANNELS} ternary channels); use a solver "
            "that works on u directly (sphere, scip, gurobi)"
        )
    return np.array(list(itertools.product(*levels)), dtype=np.int8).reshape(-1, m)


def pattern_codes(levels: tuple[tuple[int, ...], ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(index, radix)``: ``index[i][u - min_i]`` is the position of level ``u`` in ``levels[i]``
    (-1 if absent) and ``radix`` the mixed-radix place values, so a pattern's row in
    :func:`all_patterns` is ``sum_i index[i][u_i - min_i] * radix[i]``."""
    low = min(min(lv) for lv in levels)
    high = max(max(lv) for lv in levels)
    index = np.full((len(levels), high - low + 1), -1, dtype=np.int64)
    for i, lv in enumerate(levels):
        index[i, np.array(lv) - low] = np.arange(len(lv))
    sizes = np.array([len(lv) for lv in levels], dtype=np.int64)
    radix = np.ones(len(levels), dtype=np.int64)
    for i in range(len(levels) - 2, -1, -1):
        radix[i] = radix[i + 1] * sizes[i + 1]
    return index, radix


def _grid_keys(vectors: np.ndarray) -> np.ndarray:
    scaled = vectors / DIRECTION_TOL
    if np.max(np.abs(scaled), initial=0.0) > 2.0**62:
        raise MpcqInputError("directions Bd u are too large to deduplicate at 1e-9; rescale B or h")
    return np.rint(scaled).astype(np.int64)


def _cluster(directions: np.ndarray) -> np.ndarray:
    """Cluster ids such that vectors within DIRECTION_TOL (max-norm) share an id."""
    keys = _grid_keys(directions)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    # Rounding to a grid can split two vectors that straddle a grid line: merge neighbouring cells.
    from scipy.spatial import cKDTree

    reps = uniq.astype(float) * DIRECTION_TOL
    parent = np.arange(len(uniq))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in cKDTree(reps).query_pairs(r=2 * DIRECTION_TOL, p=np.inf):
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([find(i) for i in range(len(uniq))])
    _, cluster_of_cell = np.unique(roots, return_inverse=True)
    return cluster_of_cell.ravel()[inverse]


def _cheapest(groups: np.ndarray, costs: np.ndarray, n_groups: int) -> np.ndarray:
    """For each group, the index of its cheapest member (ties: smallest index)."""
    best = np.full(n_groups, np.inf)
    np.minimum.at(best, groups, costs)
    eligible = costs <= best[groups] + COST_TIE_RTOL * (1.0 + np.abs(best[groups]))
    first = np.full(n_groups, np.iinfo(np.int64).max)
    idx = np.arange(len(groups))
    np.minimum.at(first, groups[eligible], idx[eligible])
    return first


@dataclass(frozen=True, eq=False)
class Alphabet:
    """Directions, their cheapest patterns and costs, in canonical order.

    Attributes
    ----------
    directions : ndarray (K, n)
        The distinct moves ``Bd u``.
    patterns : ndarray (K, m) int8
        The cheapest (available) pattern for each direction.
    costs : ndarray (K,)
        ``uᵀRu`` of that pattern.
    labels : ndarray (K,) int
        Labels in the *full* alphabet (``arange(K)`` when no channel is masked).
    mask : ndarray (m,) bool or None
        The available channels, ``None`` for all.
    """

    directions: np.ndarray
    patterns: np.ndarray
    costs: np.ndarray
    labels: np.ndarray
    mask: np.ndarray | None
    _pattern_label: np.ndarray = field(repr=False)
    _pattern_cost: np.ndarray = field(repr=False)
    levels: tuple = field(default=None, repr=False)  #: per-channel level sets (ternary by default)
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.levels is None:
            object.__setattr__(self, "levels", (TERNARY,) * self.patterns.shape[1])

    @classmethod
    def build(
        cls,
        Bd: np.ndarray,
        R: np.ndarray,
        levels: tuple[tuple[int, ...], ...] | None = None,
        *,
        by_pattern: bool = False,
    ) -> Alphabet:
        """The full alphabet of ``Bd`` with pattern costs ``uᵀRu`` over the level sets ``levels``
        (ternary by default). ``by_pattern``: every pattern is its own label, in lexicographic
        order over the levels (the label set when switching terms make patterns with the same
        direction differ in cost, docs/design.md §2)."""
        m = Bd.shape[1]
        levels = levels or (TERNARY,) * m
        pats = all_patterns(m, levels)
        moves = pats @ Bd.T
        pat_cost = np.einsum("ij,jk,ik->i", pats, R, pats, optimize=True)
        if by_pattern:
            every = np.arange(len(pats))
            return cls(moves, pats, pat_cost, every, None, every, pat_cost, levels=levels)
        cluster = _cluster(moves)
        n_dirs = int(cluster.max()) + 1
        rep = _cheapest(cluster, pat_cost, n_dirs)
        # canonical order: lexicographic ascending on the grid keys of the representative moves
        keys = _grid_keys(moves[rep])
        order = np.lexsort(keys.T[::-1])
        rank = np.empty(n_dirs, dtype=np.int64)
        rank[order] = np.arange(n_dirs)
        rep = rep[order]
        return cls(
            directions=moves[rep],
            patterns=pats[rep],
            costs=pat_cost[rep],
            labels=np.arange(n_dirs),
            mask=None,
            _pattern_label=rank[cluster],
            _pattern_cost=pat_cost,
            levels=levels,
        )

    def restrict(self, mask: np.ndarray) -> Alphabet:
        """The sub-alphabet reachable with the channels where ``mask`` is True."""
        if self.mask is not None:
            raise ValueError("restrict() is defined on the full alphabet")
        m = self.patterns.shape[1]
        pats = all_patterns(m, self.levels)
        usable = np.flatnonzero(np.all((pats == 0) | mask[None, :], axis=1))
        groups = self._pattern_label[usable]
        present = np.unique(groups)
        compact = np.searchsorted(present, groups)
        rep = usable[_cheapest(compact, self._pattern_cost[usable], len(present))]
        return Alphabet(
            directions=self.directions[present],
            patterns=pats[rep],
            costs=self._pattern_cost[rep],
            labels=present,
            mask=mask.copy(),
            _pattern_label=self._pattern_label,
            _pattern_cost=self._pattern_cost,
            levels=self.levels,
        )

    # ------------------------------------------------------------------ lookups
    def __len__(self) -> int:
        return len(self.labels)

    @property
    def n_full(self) -> int:
        """Size of the full (unmasked) alphabet."""
        return int(self._pattern_label.max()) + 1

    @property
    def zero_label(self) -> int:
        """Label of the zero direction (of the zero pattern)."""
        return int(self.label_of_pattern(np.zeros(self.patterns.shape[1], dtype=np.int64)))

    def pattern_index(self, u: Any) -> int | np.ndarray:
        """Row of pattern(s) ``u`` in :func:`all_patterns` of these levels (validated)."""
        arr = np.asarray(u)
        m = self.patterns.shape[1]
        if "codes" not in self._cache:
            self._cache["codes"] = (*pattern_codes(self.levels), min(min(lv) for lv in self.levels))
        index, radix, low = self._cache["codes"]
        shift = np.asarray(arr, dtype=np.int64) - low if arr.size else np.zeros(arr.shape, np.int64)
        valid = (
            arr.shape[-1:] == (m,)
            and np.all(np.asarray(arr) == np.rint(np.asarray(arr, dtype=float)))
            and np.all((shift >= 0) & (shift < index.shape[1]))
        )
        pos = index[np.arange(m), np.clip(shift, 0, index.shape[1] - 1)] if arr.shape[-1:] == (m,) else None
        if not valid or np.any(pos < 0):
            raise MpcqInputError(
                f"a pattern must have {m} entries, entry i in the level set {self._level_text()}"
            )
        code = pos @ radix
        return int(code) if np.ndim(code) == 0 else code

    def _level_text(self) -> str:
        if all(lv == self.levels[0] for lv in self.levels):
            return "{" + ", ".join(map(str, self.levels[0])) + "}"
        return "of channel i"

    def label_of_pattern(self, u: Any) -> int | np.ndarray:
        """Full-alphabet label of the direction ``Bd u`` of pattern(s) ``u`` (exact, no search)."""
        out = self._pattern_label[self.pattern_index(u)]
        return int(out) if np.ndim(out) == 0 else out

    def position(self, label: int) -> int:
        """Row of full-alphabet ``label`` in this (possibly masked) alphabet; KeyError if absent."""
        labels = self.labels
        if 0 <= label < len(labels) and labels[label] == label:  # rows 0..label all present (unmasked)
            return int(label)
        pos = int(np.searchsorted(labels, label))
        if pos >= len(self.labels) or self.labels[pos] != label:
            raise KeyError(f"direction {label} is not available under this channel mask")
        return pos

    def contains(self, label: int) -> bool:
        """Whether full-alphabet ``label`` is available here."""
        labels = self.labels
        if 0 <= label < len(labels) and labels[label] == label:
            return True
        pos = int(np.searchsorted(labels, label))
        return pos < len(self.labels) and self.labels[pos] == label

    def nearest(self, vectors: Any, *, exclude_zero: bool = False) -> np.ndarray:
        """Full-alphabet labels of the available directions nearest to ``vectors`` (kd-tree).

        Parameters
        ----------
        vectors : array (n,) or (B, n)
        exclude_zero : bool
            Leave the zero direction out (the partition of the paper's mapping figure).
        """
        from scipy.spatial import cKDTree

        key = ("kdtree", exclude_zero)
        if key not in self._cache:
            keep = np.ones(len(self), dtype=bool)
            if exclude_zero:
                keep &= np.any(np.abs(self.directions) > DIRECTION_TOL, axis=1)
            self._cache[key] = (cKDTree(self.directions[keep]), self.labels[keep])
        tree, labels = self._cache[key]
        arr = np.asarray(vectors, dtype=float)
        _, idx = tree.query(arr)
        return labels[idx]
