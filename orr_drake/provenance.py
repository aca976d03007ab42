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


def numerics_fingerprint() -> str:
    """A short hash of this machine's floating-point kernels, as the simulation meets them.

    numpy picks its float64 ``sin``/``cos``/``exp``/``log``/``arctan2``/... kernels by CPU
    (``numpy.lib.introspect.opt_func_info``: AVX2 and AVX-512 machines run different ones,
    which differ in the last bit for some inputs) and OpenBLAS its matrix kernels; such
    last-bit differences grow into other trajectories over an episode. Trajectories are
    bit-identical run to run on one machine, and across machines only where this
    fingerprint agrees: a recorded evaluation stores it (``summary.json``'s ``meta``), and
    the tests that replay recorded episodes cell for cell run only where it matches.
    """
    import hashlib

    import numpy as np

    x = np.linspace(-12.0, 12.0, 4099)
    y = x[::-1] + 0.37
    parts = [np.sin(x), np.cos(x), np.exp(x / 3.0), np.log(np.abs(x) + 0.5), np.arctan2(x, y),
             np.arctan(x), np.tanh(x), np.tan(x / 8.0), np.power(np.abs(x) + 1.0, 0.37), np.hypot(x, y)]
    a = np.sin(np.arange(64 * 64, dtype=float)).reshape(64, 64)
    parts += [a @ a.T, np.linalg.inv(a @ a.T + 64.0 * np.eye(64)), a[:3, :3] @ a[3:6, :3]]
    digest = hashlib.sha256()
    for p in parts:
        digest.update(np.ascontiguousarray(p, dtype=np.float64).tobytes())
    return digest.hexdigest()[:16]


def file_digest(path: str | Path, length: int = 16) -> str:
    """The first ``length`` hex digits of a file's SHA-256: which checkpoint a recorded
    evaluation ran, whatever its path says."""
    import hashlib

    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:length]
