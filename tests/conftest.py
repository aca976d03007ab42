"""Shared test helpers."""

from __future__ import annotations

import os

# Tests never depend on threads racing; keep BLAS single-threaded for repeatability.
os.environ.setdefault("OMP_NUM_THREADS", "1")
