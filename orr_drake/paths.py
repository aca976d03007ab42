"""Where the project's files live on disk (no heavy imports: the CLI reads this at start)."""

from __future__ import annotations

from pathlib import Path

#: Shipped policies: ``models/<method>_<scenario>/policy.pt`` at the repository root.
MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
