"""Training checkpoint files shared by the PPO (``learning.train``) and DQN
(``learning.dqn``) trainers: reading one, finding the latest, checking that a resume
continues the same run, the seed offset of a resumed run, and catching the signals that
stop a run at a clean boundary."""

from __future__ import annotations

import glob
import json
import os
import re
import signal
import threading
import warnings
from pathlib import Path
from typing import Any

import torch

from orr_drake.config import brief
from orr_drake.errors import OrrError

#: Added to the env seed of a resumed run (plus the steps done), so it meets new episodes.
RESUME_SEED_OFFSET = 10**8


def checkpoint_steps(path: str | Path) -> int:
    """The step count in a ``PREFIX_<steps>_steps.pt`` name (0 if it has none)."""
    m = re.search(r"_(\d+)_steps\.pt$", str(path))
    return int(m.group(1)) if m else 0


def latest_checkpoint(ckpt_dir: str | Path, prefix: str = "ppo") -> Path | None:
    """The training checkpoint (``PREFIX_<steps>_steps.pt``) with the most steps in ``ckpt_dir``.

    SB3 ``.zip`` checkpoints of older runs are never loaded (SB3's loader unpickles, so a
    checkpoint directory from someone else could run their code); a directory holding only
    those starts afresh, with a warning."""
    best, best_steps = None, -1
    for p in glob.glob(os.path.join(str(ckpt_dir), f"{prefix}_*_steps.pt")):
        m = re.search(r"_(\d+)_steps\.pt$", p)
        if m and int(m.group(1)) > best_steps:
            best, best_steps = Path(p), int(m.group(1))
    if best is None and glob.glob(os.path.join(str(ckpt_dir), f"{prefix}_*_steps.zip")):
        warnings.warn(f"{ckpt_dir}: only SB3 .zip checkpoints (pickled, never loaded); starting afresh",
                      stacklevel=2)
    return best


def read_checkpoint(path: str | Path, fmt: str, what: str, required: tuple[str, ...] = ()) -> dict[str, Any]:
    """The payload of a checkpoint of format ``fmt`` (``torch.load`` with ``weights_only=True``:
    no code runs from the file); one-line ``OrrError`` naming the file and ``what`` it should
    be when it is unreadable, of another format, or lacks a ``required`` key."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # any unreadable file is the same user error
        raise OrrError(f"{path}: cannot read {what} ({type(e).__name__})") from None
    ours = isinstance(payload, dict) and payload.get("format") == fmt
    if not (ours and all(k in payload for k in required)):
        raise OrrError(f"{path}: not an orr_drake {what} (expected format {fmt!r})")
    return payload


def check_resume_settings(path: str | Path, theirs: Any, settings: dict[str, Any]) -> None:
    """One-line ``OrrError`` unless the checkpoint's settings ``theirs`` are ``settings`` (as
    JSON would store them): a resume must continue the same run."""
    ours = json.loads(json.dumps(settings))
    theirs = theirs if isinstance(theirs, dict) else {}
    if theirs != ours:
        changed = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise OrrError(f"{path}: field 'settings': written by a run with other {', '.join(changed)} "
                       f"({brief({k: theirs.get(k) for k in changed})}); resume with the same options")


class StopSignals:
    """Notes the first SIGINT or SIGTERM instead of dying (``signum``), so a trainer can
    stop at its next clean boundary; ``restore`` puts the previous handlers back. Only on
    the main thread, where signals arrive; elsewhere it does nothing."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            def note(signum: int, _frame: Any) -> None:
                if self.signum is None:
                    self.signum = signum
            self._previous = {s: signal.signal(s, note) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}


__all__ = ["RESUME_SEED_OFFSET", "StopSignals", "check_resume_settings", "checkpoint_steps",
           "latest_checkpoint", "read_checkpoint"]
