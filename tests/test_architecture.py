"""The package's imports run one way, from a higher layer to a lower one (docs/design.md).

Every ``import`` / ``from ... import`` of an ``orr_drake`` module is read with ``ast``,
at module level and inside functions alike, and checked against ``LAYERS``: a module may
import from its own layer or a lower one, never a higher one. Within a layer, the import
graph must have no cycle.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "orr_drake"

#: The layer table, lowest first (the same table is in docs/design.md). A module belongs to
#: the first entry that is its name or a package above it.
LAYERS: list[tuple[str, ...]] = [
    ("orr_drake._kernels", "orr_drake.errors", "orr_drake.config", "orr_drake.objects", "orr_drake.geometry",
     "orr_drake.seeding", "orr_drake.fileio", "orr_drake.timing", "orr_drake.paths", "orr_drake.provenance",
     "orr_drake.occupancy_map"),
    ("orr_drake.plants",),
    ("orr_drake.reasoning",),
    ("orr_drake.systems",),
    ("orr_drake.policy",),
    ("orr_drake.controllers",),
    ("orr_drake.methods",),
    ("orr_drake.diagram",),
    ("orr_drake.learning",),
    ("orr_drake.runner",),
    ("orr_drake.bench", "orr_drake.evaluation"),
    ("orr_drake.cli", "orr_drake.__main__", "orr_drake"),
]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int:
    best, depth = None, -1
    for i, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and name.count(".") > depth:
                best, depth = i, name.count(".")
    if best is None:
        raise AssertionError(f"{module} is in no layer of LAYERS: add it to the table (and docs/design.md)")
    return best


def imports_of(path: Path) -> list[tuple[str, int]]:
    """``(imported orr_drake module, line)`` for every import in ``path``."""
    mod = module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "orr_drake" or target.startswith("orr_drake."):
                # ``from orr_drake.x import y`` may name a submodule y.
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    known = (PACKAGE.parent / Path(*sub.split("."))).with_suffix(".py").is_file() or (
                        PACKAGE.parent / Path(*sub.split(".")) / "__init__.py").is_file()
                    out.append((sub if known else target, node.lineno))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "orr_drake" or alias.name.startswith("orr_drake."):
                    out.append((alias.name, node.lineno))
    return out


def all_modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer() -> None:
    for path in all_modules():
        layer_of(module_name(path))


def test_imports_run_from_higher_layers_to_lower_ones() -> None:
    bad = []
    for path in all_modules():
        mod = module_name(path)
        for target, line in imports_of(path):
            if layer_of(target) > layer_of(mod):
                where = f"{path.relative_to(PACKAGE.parent)}:{line}"
                lo, hi = layer_of(mod), layer_of(target)
                bad.append(f"{where}: {mod} (layer {lo}) imports {target} (layer {hi})")
    assert not bad, "imports that reach up:\n" + "\n".join(bad)


def test_no_import_cycles() -> None:
    graph: dict[str, set[str]] = {}
    for path in all_modules():
        mod = module_name(path)
        # A package's own __init__ is imported by its submodules implicitly; only explicit edges count.
        graph.setdefault(mod, set()).update(t for t, _ in imports_of(path) if t != mod)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_the_checker_catches_an_upward_import(tmp_path: Path) -> None:
    # The checker itself must be able to fail: a systems module importing diagram.
    fake = PACKAGE / "systems" / "lidar.py"
    tree = imports_of(fake) + [("orr_drake.diagram", 1)]
    assert any(layer_of(t) > layer_of("orr_drake.systems.lidar") for t, _ in tree)
    assert layer_of("orr_drake.policy.system") < layer_of("orr_drake.methods.orr")
    with pytest.raises(AssertionError):
        layer_of("numpy")


def test_import_and_a_classical_episode_leave_torch_out() -> None:
    code = (
        "import sys, orr_drake\n"
        "assert 'pydrake.systems.framework' not in sys.modules, 'import orr_drake loads Drake'\n"
        "from orr_drake import build_navigation_diagram, load_scenario, simulate\n"
        "cfg = load_scenario('indoor_dynamic', {'task.time_limit_s': 2.0})\n"
        "r = simulate(build_navigation_diagram(cfg, method='classical', seed=0))\n"
        "assert r.steps > 0\n"
        "heavy = sorted(m for m in ('torch', 'torch_geometric', 'stable_baselines3') if m in sys.modules)\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"a classical episode imported {out.stdout.strip()}"
