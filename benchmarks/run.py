"""Run the benchmarks (same as ``orr-nav bench``) and save their figures as JSON.

    python benchmarks/run.py [--ticks N] [--json FILE]
"""

from __future__ import annotations

import sys

from orr_drake.cli import main

sys.exit(main(["bench", *sys.argv[1:]]))
