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
target direction ``j`` reads the source unit of ``O⁻¹ d_j``; :func:`mpcq.learn.rl.dqn.train_dqn` then
fine-tunes it (``mpcq transfer finetune``).

Examples
--------
>>> import numpy as np, mpcq
>>> from mpcq.learn.transfer import check_transfer
>>> paper, rotated = mpcq.load_scenario("paper"), mpcq.load_scenario("paper-rotated")
>>> report = check_transfer(paper, [[0, 1], [-1, 0]], rotated)
>>> report.similar, report.channels, report.alphabet_invariant
(True, 'same', True)
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from mpcq.common.checks import as_state, as_states, batch_masks, mask_groups, normalise_mask
from mpcq.common.errors import MpcqInputError
from mpcq.core.loading import load_scenario
from mpcq.core.policy import LabelPolicy, Policy
from mpcq.core.scenario import Scenario
from mpcq.learn.checkpoint import checkpoint_header
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.rl.dqn import state_scale

__all__ = [
    "MAPPERS",
    "SIMILARITY_TOL",
    "MappedPolicy",
    "NearestDirection",
    "TransferCheck",
    "absorb",
    "as_transform",
    "check_transfer",
    "hebb_oja_nearest",
    "map_policy",
    "output_permutation",
    "transfer_target",
]

if TYPE_CHECKING:
    pass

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
class MappedPolicy(LabelPolicy):
    """A source policy used on a target system through ``O`` (Lemma 1); see :func:`map_policy`."""

    #: a mapped policy picks target directions
    has_labels = True

    def __init__(
        self, policy: Policy, O: np.ndarray, target: Scenario, check: TransferCheck, mapper: str
    ) -> None:
        self.source = policy
        self.O = O
        self.O_inv = np.linalg.inv(O)
        self.scenario = target
        self.check = check
        self.kind = policy.kind  # a mapped surrogate is judged as a surrogate, a mapped DQN as a DQN
        self.horizon = policy.horizon
        self.description = policy.description
        self.nearest = NearestDirection(target, mapper)
        self._source_dirs = policy.scenario.alphabet().directions
        source = policy.meta if isinstance(policy, MLPPolicy) else {"kind": policy.kind}
        self.meta = {
            **{k: v for k, v in source.items() if k in ("kind", "architecture", "features")},
            "transfer": {"O": O.tolist(), "mapper": mapper, **check.to_dict()},
        }

    def __repr__(self) -> str:
        return f"MappedPolicy({self.source!r} -> {self.scenario.name!r}, mapper={self.nearest.mapper!r})"

    def _source_mask(self, mask: np.ndarray | None) -> np.ndarray | None:
        # the target's channel i is the source's channel i only when B_o = O B
        return mask if self.check.channels == "mapped" else None

    def _source_general(self, u_prev: Any, reference: Any) -> dict:
        """The general-class keywords the source gets: the previous pattern carries over where the
        channels do (``B_o = O B``); a reference has no meaning in the source's coordinates."""
        if reference is not None:
            raise MpcqInputError(
                "a mapped policy follows its source's system to emulate; it takes no reference"
            )
        if u_prev is None or not self.source.scenario.switching:
            return {}
        if self.check.channels != "mapped":
            raise MpcqInputError(
                "the source measures its moves from u_prev, and the target's channels are not the "
                "source's (B_o != O B): this policy cannot be mapped onto a switching target"
            )
        return {"u_prev": u_prev}

    def act(
        self,
        x_qs: Any,
        x_ref: Any = None,
        available: Any = None,
        *,
        u_prev: Any = None,
        reference: Any = None,
    ) -> int:
        """The label of the target direction this policy picks for one state pair."""
        n, m = self.scenario.n, self.scenario.m
        z_qs, z_ref = as_state(x_qs, n, "x_qs"), as_state(x_ref, n, "x_ref")
        mask = normalise_mask(available, m)
        general = self._source_general(u_prev, reference)
        label = self.source.act(
            self.O_inv @ z_qs, self.O_inv @ z_ref, available=self._source_mask(mask), **general
        )
        return int(self.nearest(self.O @ self._source_dirs[label], mask)[0])

    def act_batch(
        self, Xqs: Any, Xref: Any = None, available: Any = None, *, u_prev: Any = None, reference: Any = None
    ) -> np.ndarray:
        """Labels (B,) for target states (B, n); ``available`` is (m,) for all or (B, m) per row."""
        n, m = self.scenario.n, self.scenario.m
        Z, Zr = as_states(Xqs, n, "Xqs"), as_states(Xref, n, "Xref")
        masks = batch_masks(available, len(Z), m)
        source_masks = masks if self.check.channels == "mapped" else None
        general = self._source_general(u_prev, reference)
        labels = self.source.act_batch(Z @ self.O_inv.T, Zr @ self.O_inv.T, available=source_masks, **general)
        moved = self._source_dirs[labels] @ self.O.T
        if masks is None:
            return self.nearest(moved)
        out = np.empty(len(Z), dtype=np.int64)
        for mask, rows in mask_groups(masks):
            out[rows] = self.nearest(moved[rows], mask)
        return out


def map_policy(
    policy: Policy,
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
        Any :class:`~mpcq.core.policy.Policy` (a surrogate, a DQN) with ``meta``.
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
    >>> from mpcq.learn.transfer import map_policy
    >>> pol = mpcq.load_policy("surrogates/paper-N3-default")  # doctest: +SKIP
    >>> rotated = map_policy(pol, [[0, 1], [-1, 0]], "paper-rotated")  # doctest: +SKIP
    >>> mpcq.simulate("paper-rotated", rotated, [0.0, 1.0], 70).tracking_cost  # doctest: +SKIP
    """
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


def absorb(
    policy: MLPPolicy, O: Any, target_scenario: Scenario | str, *, allow_nonsimilar: bool = False
) -> MLPPolicy:
    """Theorem 1: the target Q network built from a source DQN.

    The first linear layer absorbs ``diag(O⁻¹, O⁻¹)`` (in the network's scaled input coordinates)
    and the output units are permuted by :func:`output_permutation`; the other layers are copied.
    Without channel masks its greedy policy is the :func:`map_policy` of ``policy`` whenever the
    snap is exact. Returns a DQN policy for the target (an :class:`~mpcq.learn.mlp.MLPPolicy`).
    """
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
