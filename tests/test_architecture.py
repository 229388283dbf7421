"""The layering the README promises: dependencies point one way.

atmos_warp (physics, tables, the geometry and image files both others share) imports neither
fit, render nor app; fit and render import only atmos_warp (not each other); app, the command
line and the demo, sits on top. Checked on the source, so a lazy import inside a function
counts as much as one at the top.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"atmos_warp": {"fit", "render", "app"}, "fit": {"render", "app"}, "render": {"fit", "app"}}


def imported_packages(path: Path) -> set[str]:
    packages = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            packages.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            packages.add(node.module.split(".")[0])
    return packages


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_the_layers_below(package):
    offending = {
        str(path.relative_to(ROOT)): sorted(imported_packages(path) & FORBIDDEN[package])
        for path in sorted((ROOT / package).rglob("*.py"))
        if imported_packages(path) & FORBIDDEN[package]
    }
    assert not offending, f"{package} imports a layer above or beside it: {offending}"


def test_the_layer_check_sees_an_upward_import(tmp_path):
    module = tmp_path / "bad.py"
    module.write_text("def f():\n    from render.image import render_image\n")
    assert "render" in imported_packages(module)
