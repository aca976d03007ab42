"""Shared test helpers."""

from __future__ import annotations

import os

from hypothesis import settings

# Tests never depend on threads racing; keep BLAS single-threaded for repeatability.
os.environ.setdefault("OMP_NUM_THREADS", "1")

# The property tests draw the same examples on every run and machine (a suite that passes
# passes again); their breadth comes from max_examples, not from a new draw each time.
settings.register_profile("orr_drake", derandomize=True)
settings.load_profile("orr_drake")
