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
    "evaluation": {"torch", "numpy", "gpytorch", "lightning", "jsonargparse", "yaml", "matplotlib", "tqdm", "socialforce", "filelock"},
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


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _top_level_imports(path: Path) -> set[str]:
    """gsc_torch modules imported at import time (module level, outside ``if TYPE_CHECKING``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()

    def visit(nodes: list[ast.stmt]) -> None:
        for node in nodes:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            if isinstance(node, (ast.If, ast.Try, ast.With)):
                visit(node.body)
                visit(getattr(node, "orelse", []))
                for h in getattr(node, "handlers", []):
                    visit(h.body)
                continue
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name.startswith("gsc_torch"))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = _module_name(path).split(".")
                    if path.name != "__init__.py":
                        base = base[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                if mod.startswith("gsc_torch"):
                    out.add(mod)
                    out.update(f"{mod}.{a.name}" for a in node.names)  # `from .pkg import module`

    visit(tree.body)
    return out


def test_no_import_circles() -> None:
    """No module imports (at import time) a module that imports it back, however indirectly."""
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph = {m: {i for i in _top_level_imports(p) if i in files and i != m} for m, p in files.items()}
    # a package's __init__ importing its own submodules is how packages work, not a circle
    for m in graph:
        graph[m] = {i for i in graph[m] if not (files[m].name == "__init__.py" and i.startswith(m + "."))}
        graph[m] = {i for i in graph[m] if not (files.get(i) and files[i].name == "__init__.py" and m.startswith(i + "."))}
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n) :] + [n]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if n not in state:
                dfs(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            dfs(m)


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")), ids=lambda p: str(p.relative_to(PKG)))
def test_no_private_names_across_layers(path: Path) -> None:
    """A private name (``_x``) of a module is used only inside its own layer."""
    layer = layer_of(path)
    tree = ast.parse(path.read_text(), filename=str(path))
    imported: dict[str, str] = {}  # local name -> layer it came from
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("gsc_torch")):
            if node.level:
                base = path.relative_to(PKG).parent.parts
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                parts = [*base, *(node.module.split(".") if node.module else [])]
            else:
                parts = (node.module or "").split(".")[1:]
            src = parts[0] if parts and parts[0] in LAYERS else "core"
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__") and src != layer:
                    raise AssertionError(f"{path.relative_to(PKG)} ({layer}) imports private {a.name!r} from the {src} layer")
                imported[a.asname or a.name] = src
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            src = imported.get(node.value.id)
            if src is not None and src != layer and node.attr.startswith("_") and not node.attr.startswith("__"):
                raise AssertionError(f"{path.relative_to(PKG)} ({layer}) uses private {node.value.id}.{node.attr} of the {src} layer")
