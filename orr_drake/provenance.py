"""Where a trained artefact came from: the commit its run started at."""

from __future__ import annotations

import subprocess
from pathlib import Path


def git_commit() -> str | None:
    """The repository's HEAD commit, or None outside a git checkout (read once, when a
    run starts: the tree may move on while it trains)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None
