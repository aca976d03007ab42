"""Benchmarks behind ``orr-nav bench``, in one place.

``report.run_benchmarks`` runs the sections; ``core`` holds the reference tick, the
benchmark scene and the world + sensors figures; ``perception``, ``relation_graph``,
``planning``, ``decision`` and ``training`` the figures of each part. The decision and
training sections import torch only when they run.
"""

from orr_drake.bench.report import SECTIONS, run_benchmarks

__all__ = ["SECTIONS", "run_benchmarks"]
