"""Mapping-based transfer (Section IV): reuse a policy learned for ``ẋ = Hx`` on ``ż = H_o z``.

For ``H_o = O H O⁻¹`` the paper's Lemma 1 builds the target policy
``F_o(f_o) = M(O · F(diag(O⁻¹, O⁻¹) f_o))``: transform the target's features into the source's
coordinates, ask the source policy, map its direction back by ``O`` and snap it to the nearest
*available* direction of the target alphabet (``M``). :func:`map_policy` does this for any policy
(surrogate or DQN). It transforms the *states* ``(z_qs, z_ref) → (O⁻¹ z_qs, O⁻¹ z_ref)`` and lets
the source policy compute its own features: for the linear features (the error, the LTI direction
``v``, the LTI state) this is exactly ``diag(O⁻¹, O⁻¹) f_o``, as ``Φ_o = O Φ O⁻¹``.

Two target channel sets are supported (:func:`check_transfer` tells which one a target has):

* ``"same"``: ``B_o = B``, the same physical channels. The source policy is asked without a mask
  (its channels are not the target's) and ``M`` snaps to the nearest available target direction;
  the snap is exact when ``O`` maps the alphabet onto itself (``paper`` with ``O = [[0,1],[-1,0]]``).
* ``"mapped"``: ``B_o = O B``, channel ``i`` of the target is channel ``i`` of the source seen
  through ``O``: the source policy gets the target's channel mask and its move maps exactly.

Transfer as initialisation (Theorem 1): :func:`absorb` builds the target Q network from the source
one, the first linear layer absorbing ``diag(O⁻¹, O⁻¹)`` and the output units permuted so that
target direction ``j`` reads the source unit of ``O⁻¹ d_j``; :func:`mpcq.rl.dqn.train_dqn` then
fine-tunes it (``mpcq transfer finetune``).

Examples
--------
>>> import numpy as np, mpcq
>>> from mpcq.transfer import check_transfer
>>> paper, rotated = mpcq.load_scenario("paper"), mpcq.load_scenario("paper-rotated")
>>> report = check_transfer(paper, [[0, 1], [-1, 0]], rotated)
>>> report.similar, report.channels, report.alphabet_invariant
(True, 'same', True)
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from mpcq.alphabet import normalise_mask
from mpcq.checks import as_state, as_states, batch_masks, mask_groups
from mpcq.errors import MpcqInputError
from mpcq.policy import describe
from mpcq.scenario import Scenario
from mpcq.simulate import PAPER_TEST_PROTOCOL, ClosedLoopProtocol

if TYPE_CHECKING:
    from mpcq.evaluate import ClosedLoopReport

MAPPERS = ("kdtree", "hebb-oja")
#: relative tolerance of the similarity ``H_o ≈ O H O⁻¹`` (and of ``A``, ``B`` matches)
SIMILARITY_TOL = 1e-6


# ---------------------------------------------------------------------- checks
@dataclass(frozen=True)
class TransferCheck:
    """What :func:`check_transfer` found.

    Attributes
    ----------
    similar : bool
        ``H_o ≈ O H O⁻¹`` (relative error ``similarity_error`` ≤ 1e-6).
    source_eigenvalues, target_eigenvalues : list of complex
        Eigenvalues of ``H`` and ``H_o`` (equal for a similarity).
    channels : str
        ``"same"`` (``B_o = B``) or ``"mapped"`` (``B_o = O B``).
    alphabet_invariant : bool
        ``O`` maps the source alphabet onto itself.
    exact_snap : bool
        ``O`` maps the source alphabet onto the *target* alphabet, so ``M`` never has to round.
    weights_equivariant : bool
        ``Q, P, R`` of the target are the source's seen through ``O`` (``Q_o = O⁻ᵀ Q O⁻¹``, same
        ``R``): then the target's exact MPC is the source's conjugated by ``O``.
    """

    similar: bool
    similarity_error: float
    source_eigenvalues: list
    target_eigenvalues: list
    channels: str
    alphabet_invariant: bool
    exact_snap: bool
    weights_equivariant: bool

    def to_dict(self) -> dict:
        out = asdict(self)
        for key in ("source_eigenvalues", "target_eigenvalues"):
            out[key] = [_complex_text(z) for z in out[key]]
        return out


def _complex_text(z: complex) -> str:
    z = complex(z)
    return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"


def as_transform(O: Any, n: int) -> np.ndarray:
    """``O`` as a validated invertible ``(n, n)`` matrix."""
    try:
        mat = np.asarray(O, dtype=float)
    except (TypeError, ValueError):
        raise MpcqInputError(f"O must be a {n}x{n} matrix of numbers") from None
    if mat.shape != (n, n):
        raise MpcqInputError(f"O must be {n}x{n} for this scenario, got shape {mat.shape}")
    if not np.all(np.isfinite(mat)):
        raise MpcqInputError("O has NaN or infinite entries")
    if np.linalg.cond(mat) > 1e12:
        raise MpcqInputError("O is singular (or nearly): a change of coordinates must be invertible")
    return mat


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.linalg.norm(a - b) <= SIMILARITY_TOL * max(1.0, np.linalg.norm(b)))


def _maps_onto(O: np.ndarray, source: np.ndarray, target: np.ndarray) -> bool:
    """Whether ``{O d : d ∈ source}`` equals the set ``target`` (rows), to rounding."""
    if len(source) != len(target):
        return False
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(target).query(source @ O.T)
    return bool(
        np.all(dist < 1e-9 * max(1.0, np.abs(target).max())) and len(set(idx.tolist())) == len(target)
    )


def check_transfer(
    source: Scenario, O: Any, target: Scenario, *, allow_nonsimilar: bool = False
) -> TransferCheck:
    """Check that a policy for ``source`` can be transferred to ``target`` through ``O``.

    Raises
    ------
    MpcqInputError
        When the state dimensions or sample times differ, ``O`` is not an invertible ``n×n``
        matrix, ``B_o`` is neither ``B`` nor ``O B``, ``A_o ≠ O A O⁻¹``, or ``H_o`` is not similar
        to ``H`` through ``O`` (the message names both sets of eigenvalues) unless
        ``allow_nonsimilar``, which warns instead.
    """
    if target.n != source.n:
        raise MpcqInputError(f"the target has {target.n} states, the source {source.n}: O cannot relate them")
    if abs(target.h - source.h) > 1e-12:
        raise MpcqInputError(
            f"the target samples at h = {target.h}, the source at h = {source.h}; use the same h"
        )
    O = as_transform(O, source.n)
    Oinv = np.linalg.inv(O)
    conj_H = O @ source.H @ Oinv
    err = float(np.linalg.norm(target.H - conj_H) / max(np.linalg.norm(target.H), 1e-300))
    similar = err <= SIMILARITY_TOL
    eig_src = sorted(np.linalg.eigvals(source.H), key=lambda z: (z.real, z.imag))
    eig_tgt = sorted(np.linalg.eigvals(target.H), key=lambda z: (z.real, z.imag))
    if not similar:
        text = (
            f"H_o is not O H O⁻¹ (relative error {err:.3g}): eigenvalues of H_o "
            f"{', '.join(map(_complex_text, eig_tgt))} vs H {', '.join(map(_complex_text, eig_src))}"
        )
        if not allow_nonsimilar:
            raise MpcqInputError(
                text + "; Lemma 1 needs a similarity. Pass --allow-nonsimilar to transfer anyway"
            )
        warnings.warn(text + "; transferring anyway: the mapped policy is only a heuristic", stacklevel=2)
    if not _close(target.A, O @ source.A @ Oinv):
        raise MpcqInputError("the target's A is not O A O⁻¹: the quantised systems are not related by O")
    if _close(target.B, source.B):
        channels = "same"
    elif _close(target.B, O @ source.B):
        channels = "mapped"
    else:
        raise MpcqInputError(
            "the target's B must be the source's B (the same channels) or O B (the channels seen through O)"
        )
    src_dirs, tgt_dirs = source.alphabet().directions, target.alphabet().directions
    weights = (
        _close(target.Q, Oinv.T @ source.Q @ Oinv)
        and _close(target.P, Oinv.T @ source.P @ Oinv)
        and _close(target.R, source.R)
    )
    return TransferCheck(
        similar=similar,
        similarity_error=err,
        source_eigenvalues=eig_src,
        target_eigenvalues=eig_tgt,
        channels=channels,
        alphabet_invariant=_maps_onto(O, src_dirs, src_dirs),
        exact_snap=_maps_onto(O, src_dirs, tgt_dirs),
        weights_equivariant=weights,
    )


def transfer_target(
    source: Scenario, O: Any, H: Any, *, channels: str = "same", name: str | None = None
) -> Scenario:
    """The target scenario for ``ż = H z``: ``A_o = O A O⁻¹``, ``B_o = B`` or ``O B``, same ``h``.

    The weights are the source's (the reward ``−‖e‖²`` of a DQN is unchanged).
    """
    O = as_transform(O, source.n)
    if channels not in ("same", "mapped"):
        raise MpcqInputError(f"channels must be 'same' or 'mapped', got '{channels}'")
    return Scenario.from_matrices(
        name=name or f"{source.name}-target",
        A=O @ source.A @ np.linalg.inv(O),
        B=source.B if channels == "same" else O @ source.B,
        h=source.h,
        H=H,
        P=source.P,
        Q=source.Q,
        R=source.R,
        allow_singular_R=source.allow_singular_R,
    )


# ---------------------------------------------------------------------- nearest direction (M)
def hebb_oja_nearest(
    directions: np.ndarray, vectors: np.ndarray, *, rate: float = 0.5, iterations: int = 2000
) -> np.ndarray:
    """Rows of ``directions`` nearest to each of ``vectors`` by a Hebb–Oja competition.

    One unit per direction ``w_i``. Its Hebbian response to a query ``x`` is
    ``a_i = w_iᵀx − ½‖w_i‖²`` (``= ½(‖x‖² − ‖x − w_i‖²)``, largest for the nearest direction),
    rescaled to ``[−1, 0]`` per query. The unit activities ``y`` (initially uniform) follow
    Hebbian growth with Oja's normalising decay, ``y_i ← y_i + η y_i (a_i − Σ_j y_j a_j)``, which
    keeps ``Σ y = 1``; the activity concentrates on the unit with the largest response, and the
    iteration stops once one unit holds 99.9 % of it (or after ``iterations`` steps). The paper
    names the method (after Sun & Baillieul) without spelling it out; this is our reading, and a
    test shows it picks the kd-tree's direction.
    """
    W = np.asarray(directions, float)
    X = np.atleast_2d(np.asarray(vectors, float))
    a = X @ W.T - 0.5 * np.sum(W**2, axis=1)[None, :]
    spread = a.max(axis=1, keepdims=True) - a.min(axis=1, keepdims=True)
    a = (a - a.max(axis=1, keepdims=True)) / np.where(spread > 0, spread, 1.0)
    y = np.full(a.shape, 1.0 / a.shape[1])
    active = np.ones(len(X), bool)
    for _ in range(iterations):
        ya = y[active]
        mean = np.sum(ya * a[active], axis=1, keepdims=True)
        ya = np.maximum(ya + rate * ya * (a[active] - mean), 0.0)
        y[active] = ya / ya.sum(axis=1, keepdims=True)
        active &= y.max(axis=1) < 0.999
        if not active.any():
            break
    return np.argmax(y, axis=1)


class NearestDirection:
    """``M``: the label of the available target direction nearest to a vector.

    ``mapper="kdtree"`` queries a kd-tree of the available directions, built once per channel mask
    and cached (by the alphabet of that mask); ``"hebb-oja"`` runs :func:`hebb_oja_nearest`.
    """

    def __init__(self, scenario: Scenario, mapper: str = "kdtree") -> None:
        if mapper not in MAPPERS:
            raise MpcqInputError(f"mapper must be one of {', '.join(MAPPERS)}, got '{mapper}'")
        self.scenario, self.mapper = scenario, mapper

    def __call__(self, vectors: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        al = self.scenario.alphabet(mask)
        if self.mapper == "kdtree":
            return np.atleast_1d(al.nearest(np.atleast_2d(vectors)))
        return al.labels[hebb_oja_nearest(al.directions, vectors)]


# ---------------------------------------------------------------------- zero-shot transfer (Lemma 1)
class MappedPolicy:
    """A source policy used on a target system through ``O`` (Lemma 1); see :func:`map_policy`."""

    def __init__(
        self, policy: Any, O: np.ndarray, target: Scenario, check: TransferCheck, mapper: str
    ) -> None:
        self.source = policy
        self.O = O
        self.O_inv = np.linalg.inv(O)
        self.scenario = target
        self.check = check
        self.kind = policy.kind  # a mapped surrogate is judged as a surrogate, a mapped DQN as a DQN
        self.horizon = policy.horizon
        self.nearest = NearestDirection(target, mapper)
        self._source_dirs = policy.scenario.alphabet().directions
        self.meta = {
            **{k: v for k, v in policy.meta.items() if k in ("kind", "architecture", "features")},
            "transfer": {"O": O.tolist(), "mapper": mapper, **check.to_dict()},
        }

    def __repr__(self) -> str:
        return f"MappedPolicy({self.source!r} -> {self.scenario.name!r}, mapper={self.nearest.mapper!r})"

    def _source_mask(self, mask: np.ndarray | None) -> np.ndarray | None:
        # the target's channel i is the source's channel i only when B_o = O B
        return mask if self.check.channels == "mapped" else None

    def act(self, x_qs: Any, x_ref: Any, available: Any = None) -> int:
        """The label of the target direction this policy picks for one state pair."""
        n, m = self.scenario.n, self.scenario.m
        z_qs, z_ref = as_state(x_qs, n, "x_qs"), as_state(x_ref, n, "x_ref")
        mask = normalise_mask(available, m)
        label = self.source.act(self.O_inv @ z_qs, self.O_inv @ z_ref, available=self._source_mask(mask))
        return int(self.nearest(self.O @ self._source_dirs[label], mask)[0])

    def act_pattern(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The cheapest available target pattern (m,) int8 of the direction :meth:`act` picks."""
        from mpcq.policy import label_pattern

        return label_pattern(self.scenario, self.act(x_qs, x_ref, available), available)

    def act_batch(self, Xqs: Any, Xref: Any, available: Any = None) -> np.ndarray:
        """Labels (B,) for target states (B, n); ``available`` is (m,) for all or (B, m) per row."""
        n, m = self.scenario.n, self.scenario.m
        Z, Zr = as_states(Xqs, n, "Xqs"), as_states(Xref, n, "Xref")
        masks = batch_masks(available, len(Z), m)
        source_masks = masks if self.check.channels == "mapped" else None
        labels = self.source.act_batch(Z @ self.O_inv.T, Zr @ self.O_inv.T, available=source_masks)
        moved = self._source_dirs[labels] @ self.O.T
        if masks is None:
            return self.nearest(moved)
        out = np.empty(len(Z), dtype=np.int64)
        for mask, rows in mask_groups(masks):
            out[rows] = self.nearest(moved[rows], mask)
        return out


def map_policy(
    policy: Any,
    O: Any,
    target_scenario: Scenario | str,
    mapper: str = "kdtree",
    *,
    allow_nonsimilar: bool = False,
) -> MappedPolicy:
    """Lemma 1: the policy ``M(O · F(diag(O⁻¹, O⁻¹) f_o))`` for ``target_scenario``.

    Parameters
    ----------
    policy : Policy
        Any :class:`~mpcq.policy.Policy` (a surrogate, a DQN) with ``meta``.
    O : array (n, n)
        The change of coordinates ``z = O x``.
    target_scenario : Scenario or str
    mapper : {"kdtree", "hebb-oja"}
        How ``M`` finds the nearest available direction.
    allow_nonsimilar : bool
        Transfer (with a warning) even when ``H_o`` is not ``O H O⁻¹``.

    Examples
    --------
    >>> import mpcq
    >>> from mpcq.transfer import map_policy
    >>> pol = mpcq.load_policy("surrogates/paper-N3-default")  # doctest: +SKIP
    >>> rotated = map_policy(pol, [[0, 1], [-1, 0]], "paper-rotated")  # doctest: +SKIP
    >>> mpcq.simulate("paper-rotated", rotated, [0.0, 1.0], 70).tracking_cost  # doctest: +SKIP
    """
    from mpcq.scenario import load_scenario

    target = load_scenario(target_scenario)
    O_mat = as_transform(O, policy.scenario.n)
    check = check_transfer(policy.scenario, O_mat, target, allow_nonsimilar=allow_nonsimilar)
    return MappedPolicy(policy, O_mat, target, check, mapper)


# ---------------------------------------------------------------------- initialisation (Theorem 1)
def output_permutation(source: Scenario, O: np.ndarray, target: Scenario) -> tuple[np.ndarray, bool]:
    """For each target label ``j``, the source label whose direction ``O`` maps nearest to ``d_j``.

    Returns ``(perm, exact)``: ``exact`` when ``O`` maps the source alphabet onto the target's, so
    ``perm`` is a bijection (Theorem 1's condition (a)); otherwise a target unit may share a source
    unit (the nearest after mapping), an initialisation only.
    """
    src = source.alphabet().directions @ np.asarray(O).T
    tgt = target.alphabet().directions
    from scipy.spatial import cKDTree

    _, perm = cKDTree(src).query(tgt)
    return perm.astype(np.int64), _maps_onto(np.asarray(O), source.alphabet().directions, tgt)


def absorb(policy: Any, O: Any, target_scenario: Scenario | str, *, allow_nonsimilar: bool = False) -> Any:
    """Theorem 1: the target Q network built from a source DQN.

    The first linear layer absorbs ``diag(O⁻¹, O⁻¹)`` (in the network's scaled input coordinates)
    and the output units are permuted by :func:`output_permutation`; the other layers are copied.
    Without channel masks its greedy policy is the :func:`map_policy` of ``policy`` whenever the
    snap is exact. Returns a DQN policy for the target (a :class:`~mpcq.surrogate.SurrogatePolicy`).
    """
    from mpcq.policy import MLPPolicy, checkpoint_header
    from mpcq.rl.dqn import state_scale
    from mpcq.scenario import load_scenario

    if policy.kind != "dqn":
        raise MpcqInputError(
            "transfer as initialisation needs a DQN (features [e, x_ref], a linear first layer); "
            "use zero-shot `mpcq transfer map` for a surrogate"
        )
    target = load_scenario(target_scenario)
    source = policy.scenario
    O_mat = as_transform(O, source.n)
    check = check_transfer(source, O_mat, target, allow_nonsimilar=allow_nonsimilar)
    O_inv = np.linalg.inv(O_mat)
    T = np.kron(np.eye(2), O_inv)  # diag(O⁻¹, O⁻¹) on s = [e, x_ref]
    src_scale, tgt_scale = np.asarray(policy.scale, float), state_scale(target)
    # net(s / scale): W1 (T s_o) / src_scale = (W1 D_src⁻¹ T D_tgt) (s_o / tgt_scale)
    first_map = np.diag(1.0 / src_scale) @ T @ np.diag(tgt_scale)
    perm, exact = output_permutation(source, O_mat, target)
    layers = [(W.copy(), b.copy()) for W, b in policy.layers]
    W1, b1 = layers[0]
    layers[0] = (W1 @ first_map, b1)
    W_out, b_out = layers[-1]
    layers[-1] = (W_out[perm], b_out[perm])
    meta = {
        **policy.meta,
        **checkpoint_header("mpcq-dqn", target),
        "normalisation": {**policy.meta["normalisation"], "scale": tgt_scale.tolist()},
        "transfer": {
            "O": O_mat.tolist(),
            "source": policy.meta.get("path", source.name),
            "output_permutation": perm.tolist(),
            "exact_permutation": exact,
            **check.to_dict(),
        },
    }
    return MLPPolicy(target, layers, np.zeros(2 * target.n), tgt_scale, ["e", "x_ref"], meta)


# ---------------------------------------------------------------------- reports (mpcq transfer, reproduce)
@dataclass(frozen=True)
class ZeroShotReport:
    """Lemma 1 measured (:func:`zero_shot_report`): the mapped policy on the target against the
    source policy on the source; ``mapped`` is the target policy (not serialised)."""

    policy: str
    source: str
    target: str
    O: list
    mapper: str
    check: dict  #: :meth:`TransferCheck.to_dict`
    source_loop: ClosedLoopReport
    target_loop: ClosedLoopReport
    decisions: dict = field(default_factory=dict)  #: side -> {"data", DecisionQuality.summary()}
    mapped: Any = field(default=None, repr=False, compare=False)

    SCHEMA = "mpcq-zero-shot/1"

    @property
    def cost_ratio(self) -> float:
        """Tracking cost on the target over that on the source, no dropout."""
        return self.target_loop.nominal.policy_cost / max(self.source_loop.nominal.policy_cost, 1e-300)

    def to_dict(self) -> dict:
        return {
            "schema": self.SCHEMA,
            "policy": self.policy,
            "source": self.source,
            "target": self.target,
            "O": self.O,
            "mapper": self.mapper,
            "check": self.check,
            "decisions": self.decisions,
            "closed_loop": {"source": self.source_loop.to_dict(), "target": self.target_loop.to_dict()},
            "cost_ratio": self.cost_ratio,
        }

    def to_markdown(self) -> str:
        c = self.check
        lines = [
            f"# Zero-shot transfer (Lemma 1): {self.policy} {self.source} → {self.target}",
            "",
            f"O = {self.O}, nearest direction by {self.mapper}.",
            "",
            f"- similarity H_o ≈ O H O⁻¹: {'yes' if c['similar'] else 'NO'} (relative error "
            f"{c['similarity_error']:.3g}; eigenvalues of H {', '.join(c['source_eigenvalues'])}, of H_o "
            f"{', '.join(c['target_eigenvalues'])})",
            f"- target channels: {c['channels']} (B_o = {'B' if c['channels'] == 'same' else 'O B'}); "
            f"O maps the alphabet onto itself: {'yes' if c['alphabet_invariant'] else 'no'}; onto the "
            f"target's (exact snap): {'yes' if c['exact_snap'] else 'no'}; target weights are the "
            f"source's through O: {'yes' if c['weights_equivariant'] else 'no'}",
        ]
        if self.decisions:
            lines += [
                "",
                "| system | test rows | optimal-aware accuracy | exact-label accuracy | mean regret |",
                "|---|---|---|---|---|",
            ]
            for side in ("source", "target"):
                q = self.decisions[side]
                lines.append(
                    f"| {side} (`{q['data']}`) | {q['rows']} | {q['optimal_aware_accuracy']:.2%} | "
                    f"{q['exact_label_accuracy']:.2%} | {q['mean_regret']:.4%} |"
                )
            gap = (
                self.decisions["target"]["optimal_aware_accuracy"]
                - (self.decisions["source"]["optimal_aware_accuracy"])
            )
            lines += ["", f"Target minus source accuracy: {100 * gap:+.2f} points."]
        for side, loop in (("source", self.source_loop), ("target", self.target_loop)):
            lines += ["", f"**{side}** ({loop.scenario}):", "", loop.to_markdown()]
        lines += ["", f"Tracking cost on the target / on the source (no dropout): {self.cost_ratio:.4f}."]
        return "\n".join(lines) + "\n"

    def write(self, out: Any) -> list:
        """``zero_shot.json``, ``zero_shot.md`` and the figures into ``out``.

        Figures: ``transfer_closed_loop.png`` (the paper's Fig. 4: the mapped policy on the target),
        ``transfer_closed_loop_dropout.png`` and ``alphabets.png`` (Fig. 5(a): the source
        directions in black, the target's in red).
        """
        from pathlib import Path

        from mpcq.io import atomic_path, write_json
        from mpcq.plots import plot_directions, plot_emulation

        out = Path(out)
        files = []
        runs = self.target_loop.trajectories
        for dropout, name, title in (
            (0, "transfer_closed_loop.png", f"{self.policy} for {self.source} mapped to {self.target}"),
            (
                1,
                "transfer_closed_loop_dropout.png",
                f"mapped {self.policy} on {self.target}, one channel dropped per step",
            ),
        ):
            if dropout in runs:
                files.append(plot_emulation(runs[dropout], out / name, title=title))
        if self.mapped is not None:
            files.append(
                plot_directions(
                    self.mapped.source.scenario.alphabet().directions,
                    out / "alphabets.png",
                    mapped=self.mapped.scenario.alphabet().directions,
                    title=f"directions of {self.source} (black) and {self.target} (red)",
                )
            )
        files.append(write_json(out / "zero_shot.json", self.to_dict()))
        with atomic_path(out / "zero_shot.md") as tmp:
            tmp.write_text(self.to_markdown())
        files.append(out / "zero_shot.md")
        return files


def zero_shot_report(
    policy: Any,
    O: Any,
    target: Scenario | str,
    *,
    mapper: str = "kdtree",
    allow_nonsimilar: bool = False,
    source_data: Any = None,
    target_data: Any = None,
    protocol: ClosedLoopProtocol = PAPER_TEST_PROTOCOL,
) -> ZeroShotReport:
    """Lemma 1 measured: the mapped policy on the target against the source policy on the source.

    With labelled test sets of both systems (``source_data``, ``target_data``) and a surrogate,
    the decisions are scored against the exact MPC of each system (optimal-aware accuracy). The
    closed loops run under ``protocol`` with and without one dropped channel per step.
    """
    from mpcq.evaluate import closed_loop_report, decision_quality, labelled_states

    mapped = map_policy(policy, O, target, mapper, allow_nonsimilar=allow_nonsimilar)
    decisions = {}
    if policy.kind == "surrogate" and source_data is not None and target_data is not None:
        for side, pol, data in (("source", policy, source_data), ("target", mapped, target_data)):
            x_qs, x_ref, labels, masks, *_ = labelled_states(data, pol.scenario, pol.horizon)
            q = decision_quality(pol, pol.scenario, pol.horizon, x_qs, x_ref, labels, masks)
            decisions[side] = {"data": str(data), **q.summary()}
    return ZeroShotReport(
        policy=describe(policy),
        source=policy.scenario.name,
        target=mapped.scenario.name,
        O=mapped.O.tolist(),
        mapper=mapper,
        check=mapped.check.to_dict(),
        source_loop=closed_loop_report(policy, protocol=protocol),
        target_loop=closed_loop_report(mapped, protocol=protocol),
        decisions=decisions,
        mapped=mapped,
    )


def finetune_config(episodes: int = 20, seed: int = 0) -> Any:
    """The DQN configuration of both arms of :func:`finetune_comparison`.

    Short runs: learning from 200 transitions on, exploration from ε = 0.1, target copies every
    100 updates; the rest is ``DQNConfig()``. The same for transferred and random weights.
    """
    from mpcq.rl.dqn import DQNConfig

    return DQNConfig(
        episodes=episodes, seed=seed, eps_start=0.1, learning_starts=200, target_every=100, eval_every=2
    )


@dataclass(frozen=True)
class FinetuneReport:
    """Theorem 1 measured (:func:`finetune_comparison`): fine-tuning from transferred vs random
    weights. ``policies`` holds the seed-0 policy of each arm and the transferred start ``init``
    (not serialised)."""

    source: str
    target: str
    O: list
    episodes: int
    seeds: int
    config: dict  #: the DQN configuration of both arms (seed aside)
    zero_shot_cost: float  #: greedy test cost of the transferred network before any fine-tuning
    yardstick: dict  #: {"name", "cost"} of the target's reward-matched MPC
    eval_episodes: list
    arms: dict  #: arm -> {"final", "curves", "returns", "seconds"} per seed
    protocol: ClosedLoopProtocol = PAPER_TEST_PROTOCOL
    policies: dict = field(default_factory=dict, repr=False, compare=False)

    SCHEMA = "mpcq-finetune/1"

    @property
    def summary(self) -> dict:
        """arm -> mean, std, min, max of the final greedy test cost over seeds."""
        return {
            arm: {
                "mean": float(np.mean(v["final"])),
                "std": float(np.std(v["final"])),
                "min": float(np.min(v["final"])),
                "max": float(np.max(v["final"])),
            }
            for arm, v in self.arms.items()
        }

    @property
    def transferred_lower(self) -> bool:
        s = self.summary
        return s["transferred"]["mean"] < s["random"]["mean"]

    def to_dict(self) -> dict:
        return {
            "schema": self.SCHEMA,
            "source": self.source,
            "target": self.target,
            "O": self.O,
            "episodes": self.episodes,
            "seeds": self.seeds,
            "config": self.config,
            "starts": self.protocol.starts,
            "steps": self.protocol.steps,
            "zero_shot_cost": self.zero_shot_cost,
            "yardstick": self.yardstick,
            "eval_episodes": self.eval_episodes,
            "arms": self.arms,
            "summary": self.summary,
            "transferred_lower": self.transferred_lower,
        }

    def to_markdown(self) -> str:
        s = self.summary
        t, r = s["transferred"], s["random"]
        verdict = (
            f"Transferred weights reach a lower mean tracking cost after {self.episodes} episodes: "
            f"{t['mean']:.4f} vs {r['mean']:.4f} ({r['mean'] / t['mean']:.3g}× lower)."
            if self.transferred_lower
            else "Transferred weights did NOT reach a lower mean tracking cost after "
            f"{self.episodes} episodes: "
            f"{t['mean']:.4f} vs {r['mean']:.4f} (worse by {t['mean'] / r['mean']:.3g}×)."
        )
        cfg = self.config
        lines = [
            f"# Transfer as initialisation (Theorem 1): {self.source} → {self.target}",
            "",
            f"O = {self.O}. Both arms: {self.episodes} episodes × {cfg['steps']} steps, ε from "
            f"{cfg['eps_start']} to {cfg['eps_end']}, learning from {cfg['learning_starts']} transitions, "
            f"target copies every {cfg['target_every']} updates, seeds 0–{self.seeds - 1}. Greedy test "
            f"tracking cost Σ‖e‖² from {self.protocol.starts} unit-circle starts × {self.protocol.steps} "
            "steps on the target.",
            "",
            "| initial weights | mean | std | min | max |",
            "|---|---|---|---|---|",
            *(
                f"| {arm} | {v['mean']:.4f} | {v['std']:.4f} | {v['min']:.4f} | {v['max']:.4f} |"
                for arm, v in s.items()
            ),
            "",
            f"The transferred network before any fine-tuning (zero-shot): {self.zero_shot_cost:.4f}; "
            f"{self.yardstick['name']} on the target: {self.yardstick['cost']:.4f}.",
            "",
            verdict,
        ]
        return "\n".join(lines) + "\n"

    def write(self, out: Any) -> list:
        """``finetune.json``, ``finetune.md``, ``finetune_curves.png`` and the paper's Fig. 6(a)/(b)
        (seed-0 closed loops after fine-tuning from random and from transferred weights) into ``out``."""
        from pathlib import Path

        from mpcq.io import atomic_path, write_json
        from mpcq.plots import plot_emulation, plot_learning_curves

        out = Path(out)
        files = []
        for arm, fig, what in (
            ("random", "finetune_random.png", "random initialisation"),
            ("transferred", "finetune_transferred.png", "transferred initialisation"),
        ):
            policy = self.policies.get(arm)
            if policy is not None:
                runs = self.protocol.run(policy, policy.scenario)
                files.append(
                    plot_emulation(
                        runs, out / fig, title=f"{self.target}: {self.episodes} episodes from {what}"
                    )
                )
        files.append(
            plot_learning_curves(
                {arm: np.array(v["returns"]) for arm, v in self.arms.items()},
                out / "finetune_curves.png",
                title=f"fine-tuning on {self.target}: transferred vs random initial weights, "
                f"mean ± std over {self.seeds} seeds",
                test_costs={arm: np.array(v["curves"]) for arm, v in self.arms.items()},
                test_episodes=np.array(self.eval_episodes),
                yardstick=(self.yardstick["name"], self.yardstick["cost"]),
            )
        )
        files.append(write_json(out / "finetune.json", self.to_dict()))
        with atomic_path(out / "finetune.md") as tmp:
            tmp.write_text(self.to_markdown())
        return [*files, out / "finetune.md"]


def finetune_comparison(
    policy: Any,
    O: Any,
    target: Scenario | str,
    *,
    episodes: int = 20,
    seeds: int = 5,
    allow_nonsimilar: bool = False,
    progress: Any = None,
) -> FinetuneReport:
    """Theorem 1 measured: fine-tuning from :func:`absorb`'s weights vs from random weights.

    For each seed both arms train ``episodes`` episodes with :func:`finetune_config` on the target;
    the report gives the greedy test tracking cost (the paper's closed-loop test) of each run,
    mean ± std per arm, the curves (cost every 2 episodes from episode 0) and the reward-matched
    MPC's cost on the target. ``progress(done, total)`` is called after each run.
    """
    from mpcq.evaluate import total_cost, yardsticks
    from mpcq.rl.dqn import greedy_tracking_cost, train_dqn
    from mpcq.scenario import load_scenario

    target = load_scenario(target)
    init = absorb(policy, O, target, allow_nonsimilar=allow_nonsimilar)
    arms: dict[str, dict[str, list]] = {
        "transferred": {"final": [], "curves": [], "returns": [], "seconds": []},
        "random": {"final": [], "curves": [], "returns": [], "seconds": []},
    }
    policies: dict[str, Any] = {"init": init}
    episodes_axis: list[int] = []
    for seed in range(seeds):
        for arm, start in (("transferred", init), ("random", None)):
            trained, history = train_dqn(finetune_config(episodes, seed), scenario=target, init=start)
            arms[arm]["final"].append(history.eval_costs[-1])
            arms[arm]["curves"].append(history.eval_costs)
            arms[arm]["returns"].append(history.returns)
            arms[arm]["seconds"].append(history.seconds)
            episodes_axis = history.eval_episodes
            if seed == 0:
                policies[arm] = trained
            if progress is not None:
                progress(2 * seed + (arm == "random") + 1, 2 * seeds)
    name, mpc = next(iter(yardsticks(init, target).items()))
    return FinetuneReport(
        source=policy.scenario.name,
        target=target.name,
        O=np.asarray(O, float).tolist(),
        episodes=episodes,
        seeds=seeds,
        config={k: v for k, v in vars(finetune_config(episodes)).items() if k != "seed"},
        zero_shot_cost=greedy_tracking_cost(init),
        yardstick={"name": name, "cost": total_cost(PAPER_TEST_PROTOCOL.run(mpc, target))},
        eval_episodes=episodes_axis,
        arms=arms,
        policies=policies,
    )
