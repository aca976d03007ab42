"""The shipped examples run, and the code base is ruff clean."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script", ["run_episode.py", "custom_diagram.py"])
def test_example_runs(script):
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / script)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr


def test_ruff_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    if not Path(ruff).exists():
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    proc = subprocess.run([ruff, "check", "orr_drake", "tests", "examples", "benchmarks"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout


def test_tests_import_shared_helpers_as_top_level_modules():
    """CI runs bare ``pytest``, which puts ``tests/`` on ``sys.path`` but not the repository
    root, so ``from tests.x import ...`` fails there while ``python -m pytest`` passes."""
    import ast

    offenders = []
    for path in sorted((ROOT / "tests").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([node.module or ""] if isinstance(node, ast.ImportFrom)
                     else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            offenders += [f"{path.name}:{node.lineno}" for n in names
                          if n == "tests" or n.startswith("tests.")]
    assert not offenders, offenders


def test_readme_python_snippet_runs():
    import re

    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README has a Python example"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "readme"})


def test_fleet_example_draws_the_paths(tmp_path):
    png = tmp_path / "fleet.png"
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "fleet_cooperative.py"), "--seed", "3",
                           "--png", str(png)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("robot ") >= 4 and png.stat().st_size > 10_000


@pytest.mark.parametrize("scene", sorted(p.name for p in (ROOT / "examples" / "scenarios").glob("*.yaml")))
def test_example_scenarios_load_and_lay_out(scene):
    from orr_drake.config import load_scenario
    from orr_drake.plants.layout import generate_layout

    cfg = load_scenario(str(ROOT / "examples" / "scenarios" / scene))
    for seed in range(3):
        layout = generate_layout(cfg, seed)
        assert layout.static_clearance(layout.start[None, :2])[0] >= cfg.robot.radius
