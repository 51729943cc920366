"""The package's imports point one way: a module imports only from its own layer or below.

Every import is read from the source (module level, inside functions, and under
``TYPE_CHECKING``) with :mod:`ast`, so a function-level import cannot hide an upward edge.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src" / "racbf"

# docs/architecture.md describes these layers; a module may import its own layer or lower ones.
LAYERS = (
    (
        "core",
        (
            "errors",
            "arrays",
            "finite",
            "atomic",
            "config",
            "dynamics",
            "geometry",
            "barrier_kernel",
            "barrier",
            "constraints",
            "gamma",
        ),
    ),
    ("data", ("data",)),
    ("control", ("control",)),
    ("learn", ("learn",)),
    ("agents", ("agents",)),
    ("sim", ("sim",)),
    ("forensics", ("forensics",)),
    ("viz", ("viz",)),
    ("pipelines", ("pipelines",)),
    ("cli", ("cli",)),
)
RANK = {name: rank for rank, (_, names) in enumerate(LAYERS) for name in names}


def layer_of(module: str) -> int | None:
    """Rank of ``racbf.<top>...`` (None for the package root and non-racbf modules)."""
    parts = module.split(".")
    if parts[0] != "racbf" or len(parts) < 2:
        return None
    return RANK[parts[1]]


def module_name(path: Path, root: Path = SRC) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, root: Path = SRC) -> list[tuple[int, str]]:
    """(line, imported module) of every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module_name(path, root).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1])
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if target == "racbf":  # `from racbf import atomic`: the names are modules
                found += [(node.lineno, f"racbf.{alias.name}") for alias in node.names]
            else:
                found.append((node.lineno, target))
    return found


def upward_imports(root: Path = SRC) -> list[str]:
    bad = []
    for path in sorted(root.rglob("*.py")):
        own = layer_of(module_name(path, root))
        if own is None:
            continue
        for line, target in imports_of(path, root):
            rank = layer_of(target)
            if rank is not None and rank > own:
                bad.append(
                    f"{path.relative_to(root)}:{line} imports {target} "
                    f"({LAYERS[own][0]} -> {LAYERS[rank][0]})"
                )
    return bad


def test_every_top_level_module_has_a_layer():
    tops = {
        p.stem if p.is_file() else p.name
        for p in SRC.iterdir()
        if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").exists()
    }
    assert tops - set(RANK) == set()


def test_no_module_imports_a_layer_above_its_own():
    assert upward_imports() == []


def test_the_checker_sees_function_level_and_relative_imports(tmp_path):
    """The walk must fail on an upward import hidden in a function (it did happen)."""
    fake = tmp_path / "racbf"
    (fake / "data").mkdir(parents=True)
    (fake / "sim").mkdir()
    for pkg in (fake, fake / "data", fake / "sim"):
        (pkg / "__init__.py").write_text("")
    (fake / "data" / "bad.py").write_text("def f():\n    from racbf.sim import rollout\n")
    (fake / "data" / "rel.py").write_text("from ..sim import x\n")
    (fake / "sim" / "ok.py").write_text("from racbf.data import scene\n")
    found = upward_imports(fake)
    assert len(found) == 2 and all("data -> sim" in f for f in found)
