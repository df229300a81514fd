"""The package's layout rules: small modules, and imports that form no circle.

Imports are read from the source with :mod:`ast`, those inside functions included (an import
hidden in a function is still a dependency), so the rules hold for what the code needs, not
only for what it imports at load time.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "uav_torchrl"
MAX_LINES = 450


def _modules() -> dict[str, Path]:
    mods = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = path
    return mods


def _imported_names(name: str, path: Path) -> set[str]:
    """Every ``uav_torchrl`` module name an import statement of ``path`` mentions."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{a.name}" for a in node.names)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of the package it imports (a ``from pkg import mod`` counts as mod)."""
    mods = _modules()
    return {name: {m for m in _imported_names(name, path) if m in mods and m != name}
            for name, path in mods.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (each holds an import circle)."""
    order, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        order[v] = low[v] = len(order)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in order:
            visit(v)
    return out


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Sub-package (``uav_torchrl.envs``, or a top-level module) -> the others it imports."""
    top = lambda m: ".".join(m.split(".")[:2])  # noqa: E731
    out: dict[str, set[str]] = defaultdict(set)
    for a, targets in graph.items():
        out[top(a)].update(top(b) for b in targets if top(b) != top(a) and top(b) != "uav_torchrl")
    return out


def test_the_circle_finder_sees_a_circle_and_a_clean_chain():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_counts_imports_inside_functions(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from uav_torchrl.envs import dynamics\n    import uav_torchrl.errors\n")
    assert {"uav_torchrl.envs.dynamics", "uav_torchrl.errors"} <= _imported_names("uav_torchrl.x", src)


def test_no_module_imports_itself_through_others():
    assert circles(import_graph()) == []


def test_no_two_sub_packages_import_each_other():
    assert circles(package_graph(import_graph())) == []


@pytest.mark.parametrize("name", sorted(_modules()))
def test_every_module_stays_small(name):
    lines = len(_modules()[name].read_text().splitlines())
    assert lines <= MAX_LINES, f"{name}: {lines} lines (at most {MAX_LINES}: split it by job)"


def _entry_points() -> list[str]:
    """``python -m`` names of the modules that run as commands."""
    names = []
    for name, path in _modules().items():
        if path.name == "__main__.py":
            names.append(name.rpartition(".")[0])
        elif 'if __name__ == "__main__":' in path.read_text():
            names.append(name)
    return sorted(names)


@pytest.mark.parametrize("command", _entry_points())
def test_every_command_is_listed_in_the_readme(command):
    readme = (PACKAGE.parent / "README.md").read_text()
    assert f"`python -m {command}" in readme, f"python -m {command} is missing from README's command table"
