"""Random channel dropout: the channels unavailable at a step of a closed loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError

__all__ = ["ChannelDropout", "as_dropout"]


@dataclass(frozen=True)
class ChannelDropout:
    """Random channel dropout: ``count`` channels per step, or each channel with probability ``p``.

    Examples
    --------
    >>> mask = ChannelDropout(count=1).sample(np.random.default_rng(0), 4)
    >>> int((~mask).sum())
    1
    """

    count: int = 0
    p: float = 0.0

    def __post_init__(self) -> None:
        if self.count < 0:
            raise MpcqInputError(f"dropout count must be >= 0, got {self.count}")
        if not 0.0 <= self.p < 1.0:
            raise MpcqInputError(f"dropout probability must be in [0, 1), got {self.p}")
        if self.count and self.p:
            raise MpcqInputError("give a dropout count or a probability, not both")

    @property
    def active(self) -> bool:
        return bool(self.count or self.p)

    def sample(self, rng: np.random.Generator, m: int) -> np.ndarray:
        """A mask of available channels (True = available)."""
        mask = np.ones(m, dtype=bool)
        if self.count:
            if self.count >= m:
                raise MpcqInputError(f"cannot drop {self.count} of {m} channels every step")
            mask[rng.choice(m, size=self.count, replace=False)] = False
        elif self.p:
            mask &= rng.random(m) >= self.p
        return mask


def as_dropout(dropout: Any) -> ChannelDropout:
    """``dropout`` as a :class:`ChannelDropout`: None (none), an int (that many channels per step),
    a float (each channel's probability) or a :class:`ChannelDropout`."""
    if dropout is None or isinstance(dropout, ChannelDropout):
        return dropout or ChannelDropout()
    if isinstance(dropout, (int, np.integer)) and not isinstance(dropout, bool):
        return ChannelDropout(count=int(dropout))
    if isinstance(dropout, float):
        return ChannelDropout(p=dropout)
    raise MpcqInputError(f"dropout must be a channel count (int) or a probability (float), got {dropout!r}")
