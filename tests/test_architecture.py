"""Imports point one way: each module imports only the stages before it."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "coopnav_env"
ORDER = [
    "config",
    "kinematics",
    "paths",
    "splines",
    "navigation",
    "kernels",
    "particle_filter",
    "likelihood",
    "world",
    "scenarios",
    "sensors",
    "recovery",
    "localization",
    "observation",
    "rendering",  # drawn from the env it is given; imports it for type checking only
    "env",
    "__init__",
    "benchmark",
]


def project_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):  # imports needed only by the type checker do not count
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            node.body = []
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("coopnav_env"):
            parts = node.module.split(".")
            if len(parts) > 1:
                names.add(parts[1])
            else:
                names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name.split(".")[1] for a in node.names if a.name.startswith("coopnav_env."))
    return names


def test_every_module_is_placed_in_the_order() -> None:
    modules = {p.stem for p in PACKAGE.glob("*.py")}  # subpackages (mrclam) sit on top of the core
    assert modules <= set(ORDER), f"place {sorted(modules - set(ORDER))} in ORDER and docs/architecture.md"


def test_imports_point_one_way() -> None:
    for path in PACKAGE.glob("*.py"):
        rank = ORDER.index(path.stem)
        for name in project_imports(path):
            if name in ORDER:
                assert ORDER.index(name) < rank or path.stem in ("__init__",), f"{path.stem} imports {name}"


def test_real_data_replay_sits_on_the_filter_not_on_the_env() -> None:
    allowed = set(ORDER[: ORDER.index("localization") + 1]) | {"mrclam"}
    for path in (PACKAGE / "mrclam").glob("*.py"):
        assert project_imports(path) <= allowed, f"mrclam/{path.name} imports {project_imports(path) - allowed}"
