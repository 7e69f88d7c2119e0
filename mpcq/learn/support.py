"""The support of a learned policy's training inputs: a box around the training features, recorded
in the checkpoint; decisions outside it are counted and warned about
(:class:`~mpcq.common.errors.OutOfSupportWarning`)."""

from __future__ import annotations

import numpy as np

__all__ = ["SUPPORT_MARGIN", "support_box"]


#: The support box is the training features' ``[min, max]`` widened by this fraction of the range
#: on each side: states on the training distribution's edge are in, twice as far out is not.
SUPPORT_MARGIN = 0.05


def support_box(features: np.ndarray, names: list[str]) -> dict:
    """The ``support`` record of a checkpoint: per-feature ``[low, high]`` of the training inputs
    ``features`` (rows, F), widened by :data:`SUPPORT_MARGIN` of each range.

    >>> box = support_box(np.array([[0.0, 1.0], [1.0, 3.0]]), ["e"])
    >>> box["low"], box["high"]
    ([-0.05, 0.9], [1.05, 3.1])
    """
    low, high = features.min(axis=0), features.max(axis=0)
    pad = SUPPORT_MARGIN * (high - low)
    return {
        "kind": "box",
        "features": list(names),
        "low": (low - pad).tolist(),
        "high": (high + pad).tolist(),
        "margin": SUPPORT_MARGIN,
        "rule": "a state is inside when every feature lies in [low, high]: the training rows' "
        f"per-feature min/max widened by {SUPPORT_MARGIN:g} of the range on each side",
    }
