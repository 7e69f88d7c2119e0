"""The one timing harness of ``mpcq bench`` and every script under ``benchmarks/``.

:func:`time_each` times calls one by one with ``time.perf_counter_ns`` (optionally until a budget is
spent), keeping each call's result, and gives a :class:`Timing`: the samples and their median,
percentiles and maximum. Reports quote medians and tails (this machine is shared and noisy; a
maximum of a few milliseconds is often one scheduler tick), and ratios measured in one run.
:func:`policy_latency` is a learned policy's single-decision and batched speed.

Examples
--------
>>> timing, results = time_each(lambda i: i * i, 5)
>>> results, len(timing.seconds), timing.median_us >= 0
([0, 1, 4, 9, 16], 5, True)
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcq.core.policy import PatternPolicy, SupportAware

__all__ = ["Timing", "policy_latency", "time_each"]


@dataclass(frozen=True)
class Timing:
    """Wall-clock seconds of individual calls, and their summary."""

    seconds: np.ndarray

    def percentile_us(self, q: float) -> float:
        return float(np.percentile(self.seconds, q) * 1e6) if len(self.seconds) else float("nan")

    @property
    def median_us(self) -> float:
        return self.percentile_us(50)

    @property
    def p95_us(self) -> float:
        return self.percentile_us(95)

    @property
    def p99_us(self) -> float:
        return self.percentile_us(99)

    @property
    def max_us(self) -> float:
        return float(self.seconds.max() * 1e6) if len(self.seconds) else float("nan")

    @property
    def total_s(self) -> float:
        return float(self.seconds.sum())

    def summary(self) -> dict[str, float | int]:
        """``count``, ``median_us``, ``p95_us``, ``p99_us``, ``max_us``: what reports record."""
        return {
            "count": len(self.seconds),
            "median_us": self.median_us,
            "p95_us": self.p95_us,
            "p99_us": self.p99_us,
            "max_us": self.max_us,
        }


def time_each(
    call: Callable[[int], Any],
    count: int,
    *,
    budget_s: float | None = None,
    warmup: int = 0,
) -> tuple[Timing, list]:
    """Time ``call(i)`` for ``i = 0..count-1``, one call at a time; stop early once ``budget_s``
    seconds have passed (the calls made so far count; None or inf: no budget). ``warmup`` untimed
    calls of ``call(0)`` come first (compilation, caches). Returns the :class:`Timing` and every
    call's result."""
    for _ in range(warmup):
        call(0)
    ns = np.zeros(count, dtype=np.int64)
    results: list = []
    clock = time.perf_counter_ns
    deadline = None if budget_s is None or not np.isfinite(budget_s) else clock() + int(budget_s * 1e9)
    done = 0
    for i in range(count):
        t0 = clock()
        results.append(call(i))
        t1 = clock()
        ns[i] = t1 - t0
        done = i + 1
        if deadline is not None and t1 > deadline:
            break
    return Timing(ns[:done] / 1e9), results


def policy_latency(policy: PatternPolicy, count: int = 2000, seed: int = 0) -> dict:
    """A policy's median and p95 single-decision latency (µs) and its batched throughput
    (decisions/s) on seeded synthetic states. A policy without labels is timed on the patterns it
    decides. Timing states are not decisions: a support-aware policy's count and warning are left
    as they were."""
    rng = np.random.default_rng(seed)
    n = policy.scenario.n
    X = rng.uniform(-1, 1, (count, n))
    Xr = X + rng.normal(scale=0.05, size=(count, n))
    act = policy.act if policy.has_labels else policy.act_pattern
    batch = policy.act_batch if policy.has_labels else policy.act_pattern_batch
    with policy.uncounted() if isinstance(policy, SupportAware) else contextlib.nullcontext():
        timing, _ = time_each(lambda i: act(X[i], Xr[i]), count)
        big_X, big_Xr = np.tile(X, (10, 1)), np.tile(Xr, (10, 1))
        whole, _ = time_each(lambda _: batch(big_X, big_Xr), 1)
    return {
        "single_median_us": timing.median_us,
        "single_p95_us": timing.p95_us,
        "batch_per_s": float(len(big_X) / whole.total_s),
        "batch_size": len(big_X),
    }
