"""The architecture as a test: imports run one way (core <- data <- models <- training <- evaluation)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "gsc_torch"
LAYERS = ["core", "data", "models", "training", "evaluation"]
THIRD_PARTY = {  # what each layer may import beyond the standard library and lower layers
    "core": {"torch", "numpy"},
    "data": {"torch", "numpy", "matplotlib", "rosbags"},
    "models": {"torch", "numpy", "gpytorch", "linear_operator"},
    "training": {"torch", "numpy", "gpytorch", "lightning", "jsonargparse", "yaml"},
    "evaluation": {"torch", "numpy", "gpytorch", "lightning", "jsonargparse", "yaml", "matplotlib", "tqdm"},
}
STDLIB_EXTRA = {"__future__"}


def layer_of(path: Path) -> str:
    rel = path.relative_to(PKG).parts
    return rel[0] if len(rel) > 1 and rel[0] in LAYERS else "core"


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = path.relative_to(PKG).parent.parts
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                names.add(".".join(("gsc_torch", *base, *(node.module.split(".") if node.module else []))))
            elif node.module:
                names.add(node.module)
    return names


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")), ids=lambda p: str(p.relative_to(PKG)))
def test_imports_respect_layers(path: Path) -> None:
    import sys

    layer = layer_of(path)
    allowed_internal = set(LAYERS[: LAYERS.index(layer) + 1])
    for name in imports(path):
        top = name.split(".")[0]
        if top == "gsc_torch":
            parts = name.split(".")
            target = parts[1] if len(parts) > 1 and parts[1] in LAYERS else "core"
            assert target in allowed_internal, f"{path.relative_to(PKG)} ({layer}) imports {name} ({target}): a higher layer"
        elif top not in sys.stdlib_module_names and top not in STDLIB_EXTRA:
            assert top in THIRD_PARTY[layer], f"{path.relative_to(PKG)} ({layer}) imports third-party {top!r}"


def test_top_level_folders_are_not_packages() -> None:
    root = PKG.parent
    for folder in ("models", "training", "configs", "checkpoints"):
        assert not (root / folder / "__init__.py").exists(), f"{folder}/ must not be a Python package (one import root)"
