"""``mpcq bench``: every solver and the surrogate on one seeded instance set
(:mod:`~mpcq.apps.bench.runner`), timed by the one harness every script under ``benchmarks/`` uses
(:mod:`~mpcq.apps.bench.timing`)."""

from mpcq.apps.bench.runner import SCHEMA, BenchConfig, BenchReport, run
from mpcq.apps.bench.timing import Timing, policy_latency, time_each

__all__ = ["SCHEMA", "BenchConfig", "BenchReport", "Timing", "policy_latency", "run", "time_each"]
