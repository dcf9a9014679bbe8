"""The layout's rules (docs/architecture.md), checked on the source: no import cycle between server
modules (imports under TYPE_CHECKING and inside functions count), no module over 500 lines, no SQL
in a route module, no lazy lookups on app.state."""

from __future__ import annotations

import ast
from pathlib import Path

from server.settings import ROOT

SERVER = ROOT / "server"
ROUTE_MODULES = ("routes.py", "pages.py", "api.py")
SQL_MARKERS = ("select(", "insert(", "text(", ".execute(")
MAX_LINES = 500


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def server_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(SERVER.rglob("*.py"))}


def imports_of(path: Path, modules: dict[str, Path]) -> set[str]:
    """Every server module `path` imports, wherever the import statement stands."""
    this = module_name(path)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            names = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for name in names:
            # `from server.admin import store` names a module; `from server.errors import X` a
            # symbol of one: keep the longest prefix that is a module.
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name and name != this:
                found.add(name)
    return found


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_find_cycle_finds_one() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_between_server_modules() -> None:
    modules = server_modules()
    graph = {name: imports_of(path, modules) for name, path in modules.items()}
    assert "server.participant.predictions" in graph["server.participant.routes"]
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_no_server_module_over_500_lines() -> None:
    long = {
        name: n
        for name, path in server_modules().items()
        if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    assert long == {}


def test_route_modules_hold_no_sql() -> None:
    routes = [p for p in SERVER.rglob("*.py") if p.name in ROUTE_MODULES]
    assert len(routes) >= 4
    offending = {
        str(p.relative_to(ROOT)): marker
        for p in routes
        for marker in SQL_MARKERS
        if marker in p.read_text(encoding="utf-8")
    }
    assert offending == {}


def test_no_lazy_lookups_on_app_state() -> None:
    offending = [
        str(p.relative_to(ROOT))
        for p in SERVER.rglob("*.py")
        if "getattr(request.app.state" in p.read_text(encoding="utf-8")
        or "getattr(app.state" in p.read_text(encoding="utf-8")
    ]
    assert offending == []


def test_the_simulator_is_only_an_http_client() -> None:
    modules = server_modules()
    assert imports_of(modules["server.simulate"], modules) == set()
