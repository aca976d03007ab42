"""Where the project's files live on disk (no heavy imports: the CLI reads this at start)."""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from orr_drake.errors import OrrError

#: Shipped policies: ``models/<method>_<scenario>/policy.pt`` at the repository root.
MODELS_DIR = Path(__file__).resolve().parents[1] / "models"

#: Which checkpoint each learned method runs by default where it is not
#: ``models/<method>_<scenario>/policy.pt`` (those folders keep the DAgger warm starts the
#: long runs started from, at the paths their commands name).
SHIPPED_FILE = "shipped.yaml"


def shipped_entries(models_dir: Path | None = None) -> dict[tuple[str, str], Path]:
    """``models/shipped.yaml`` read and checked: (method, scenario) -> checkpoint path.

    The file maps a method to a mapping of scenario names to a ``policy.pt`` path relative
    to ``models/``. No file: no entries.

    Raises:
        OrrError: one line naming the file, the field and what was expected.
    """
    root = Path(models_dir if models_dir is not None else MODELS_DIR)
    path = root / SHIPPED_FILE
    if not path.is_file():
        return {}
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise OrrError(f"{path}: cannot read ({first})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise OrrError(f"{path}: expected a mapping of method names, got {type(data).__name__}")
    out: dict[tuple[str, str], Path] = {}
    for method, scenes in data.items():
        if not isinstance(scenes, dict):
            raise OrrError(f"{path}: field '{method}': expected a mapping of scenario names to "
                           f"policy.pt paths, got {type(scenes).__name__}")
        for scenario, rel in scenes.items():
            field = f"{method}.{scenario}"
            if not isinstance(rel, str) or not rel.endswith(".pt") or Path(rel).is_absolute():
                raise OrrError(f"{path}: field '{field}': expected a .pt path relative to "
                               f"{root}, got {rel!r}")
            target = root / rel
            if not target.is_file():
                raise OrrError(f"{path}: field '{field}': no file at '{target}'")
            out[(str(method), str(scenario))] = target
    return out


def shipped_policy(method: str, scenario: str, models_dir: Path | None = None) -> Path:
    """The checkpoint ``method`` runs by default on ``scenario``: its ``models/shipped.yaml``
    entry where it has one, else ``models/<method>_<scenario>/policy.pt`` (which may not
    exist: the caller says so)."""
    root = Path(models_dir if models_dir is not None else MODELS_DIR)
    return shipped_entries(root).get((method, scenario), root / f"{method}_{scenario}" / "policy.pt")


def default_policy(method: str, scenario: str) -> Path:
    """The checkpoint ``method`` loads on ``scenario`` when none is given: ``$ORR_POLICY``
    for ``orr`` (and ``orr_raw``, which loads ``orr``'s) where it is set, else
    ``shipped_policy``. The policy loader and the evaluation's record of what ran both ask
    here, so the two cannot disagree."""
    chosen = os.environ.get("ORR_POLICY") if method == "orr" else None
    return Path(chosen) if chosen else shipped_policy(method, scenario)
