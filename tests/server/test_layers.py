"""The server's layers (see ``server/__init__.py``): no module imports from a layer above its own,
and no two modules import each other, directly or round a longer cycle.

Imports are read from the source (every ``import``/``from`` statement, also those inside functions
and under ``TYPE_CHECKING``), so a lazy import cannot hide an upward dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.paths import ROOT

# Lowest first; a module may import from its own layer and those before it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("arcsync_core",),
    # server.client is a leaf too: it imports httpx and the standard library only.
    ("server.config", "server.auth", "server.client"),
    ("server.hal",),
    ("server.machine",),
    ("server.estop",),
    ("server.loop",),
    ("server.tuning",),
    ("server.service",),
    ("server.console",),
    ("server.api",),
    ("server.bench",),
    ("server.cli",),
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    found = {}
    for package in ("arcsync_core", "server"):
        for path in sorted((ROOT / package).rglob("*.py")):
            found[_module_name(path)] = path
    return found


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports (``from pkg import module`` names the module itself)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for target in targets:
            # The longest known module the target names (a symbol's module, or the module itself).
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


def _layer(name: str) -> int:
    for rank, prefixes in enumerate(LAYERS):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            return rank
    raise AssertionError(f"{name}: in no layer of LAYERS; add its package there")


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    # A package's __init__ is imported on the way to any of its modules; only direct imports count.
    return {name: _imports(name, path, known) for name, path in modules.items()}


def test_every_module_is_in_a_layer() -> None:
    for name in _modules():
        if name != "server":
            _layer(name)


def test_no_module_imports_from_a_layer_above_its_own() -> None:
    upward = [
        f"{name} (layer {LAYERS[_layer(name)][0]}) imports {target} (layer {LAYERS[_layer(target)][0]})"
        for name, targets in _graph().items()
        if name != "server"
        for target in sorted(targets)
        if target != "server" and _layer(target) > _layer(name)
    ]
    assert not upward, "\n".join(upward)


def test_no_import_cycle() -> None:
    graph = _graph()
    # Tarjan's strongly connected components: any component of more than one module is a cycle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_checker_sees_an_upward_import(tmp_path: Path) -> None:
    """The checker itself: a lazy import inside a function is found."""
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from server.api.app import create_app\n    return create_app\n")
    assert _imports("server.machine.m", module, {"server.api.app", "server.api"}) == {"server.api.app"}
