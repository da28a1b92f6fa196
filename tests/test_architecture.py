"""Imports point down: each module imports only the layers and modules listed before it in ``coopnav_env.layers``."""

from __future__ import annotations

import ast
from pathlib import Path

from coopnav_env.layers import LAYERS, REPLAY_LAYERS, module_order

PACKAGE = Path(__file__).resolve().parents[1] / "coopnav_env"
DOCS = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
ORDER = module_order()
PACKAGES = {"mrclam"}  # sub-packages that sit on top of the layers they may import


def module_name(path: Path) -> str:
    relative = path.relative_to(PACKAGE).with_suffix("")
    return ".".join(relative.parts)


def project_imports(path: Path) -> set[str]:
    """Project modules a file imports at run time, as ``layer.module`` names."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):  # imports needed only by the type checker do not count
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            node.body = []
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("coopnav_env"):
            parts = node.module.split(".")[1:]
            if len(parts) == 1 and parts[0] in LAYERS:  # from coopnav_env.filter import kernels
                names.update(f"{parts[0]}.{alias.name}" for alias in node.names)
            elif parts:
                names.add(".".join(parts))
            else:
                names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.Import):
            names.update(".".join(a.name.split(".")[1:]) for a in node.names if a.name.startswith("coopnav_env."))
    return names


def layered_modules() -> list[Path]:
    return [
        p
        for p in PACKAGE.rglob("*.py")
        if p.relative_to(PACKAGE).parts[0] not in PACKAGES and not (p.name == "__init__.py" and p.parent != PACKAGE)
    ]


def test_every_module_is_placed_in_a_layer() -> None:
    modules = {module_name(p) for p in layered_modules()}
    assert modules <= set(ORDER), f"place {sorted(modules - set(ORDER))} in coopnav_env/layers.py"
    assert set(ORDER) <= modules, f"coopnav_env/layers.py lists missing modules {sorted(set(ORDER) - modules)}"


def test_imports_point_down() -> None:
    for path in layered_modules():
        name = module_name(path)
        rank = ORDER.index(name)
        for imported in project_imports(path):
            if name == "__init__":
                continue
            assert imported in ORDER, f"{name} imports {imported}, which is in no layer"
            assert ORDER.index(imported) < rank, f"{name} imports {imported}, which sits above it"


def test_real_data_replay_sits_on_the_filter_not_on_the_simulator() -> None:
    allowed = {m if layer == "ground" else f"{layer}.{m}" for layer in REPLAY_LAYERS for m in LAYERS[layer]}
    for path in (PACKAGE / "mrclam").glob("*.py"):
        imports = {i for i in project_imports(path) if not i.startswith("mrclam")}
        assert imports <= allowed, f"mrclam/{path.name} imports {imports - allowed}"


def test_architecture_doc_lists_the_layers() -> None:
    text = DOCS.read_text()
    for layer, modules in LAYERS.items():
        for module in modules:
            if module != "__init__":
                assert f"`{module}`" in text, f"docs/architecture.md does not name `{module}` of layer {layer}"
