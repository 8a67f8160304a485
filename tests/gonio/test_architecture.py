"""The dependency rules of docs/architecture.md, checked on the source (imports anywhere in a file,
lazy ones included)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OURS = ("rig", "sim", "acquisition", "analysis", "gonio")
HARDWARE = ("dynamixel_sdk", "serial", "rawpy", "cv2")


def imports(package: str) -> list[tuple[str, str]]:
    """(file, imported module) for every import statement in a package."""
    out = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                out += [(str(path.relative_to(ROOT)), a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                out.append((str(path.relative_to(ROOT)), node.module))
    return out


def allowed(package: str, module: str) -> bool:
    top = module.split(".")[0]
    if top not in OURS or top == package:
        return True
    if package == "sim":
        return module.startswith("analysis.models") or module in ("rig.protocols", "rig.clock")
    if package == "acquisition":
        return module in ("rig.protocols", "rig.clock")
    if package == "rig":
        return False
    if package == "analysis":
        return False
    return package == "gonio"


@pytest.mark.parametrize("package", OURS)
def test_dependencies_point_one_way(package):
    bad = [(f, m) for f, m in imports(package) if not allowed(package, m)]
    assert bad == []


def test_hardware_libraries_only_in_drivers_and_decoders():
    """No module imports a hardware library at its top level (only inside the function using it)."""
    offenders = []
    for package in OURS:
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in tree.body:  # module level only
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module:
                    names = [node.module]
                offenders += [(str(path), n) for n in names if n.split(".")[0] in HARDWARE]
    assert offenders == []


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str) -> bool:
    p = ROOT.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def import_graph(package: str) -> dict[str, set[str]]:
    """module -> the modules of the same package it imports (anywhere in the file, lazy imports and
    relative imports included; `from pkg import sub` counts as importing pkg.sub when it is a module)."""
    graph: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        name = _module_name(path)
        is_pkg = path.name == "__init__.py"
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".")[: len(name.split(".")) - node.level + (1 if is_pkg else 0)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                targets = [f"{mod}.{a.name}" if _is_module(f"{mod}.{a.name}") else mod for a in node.names]
            edges |= {t for t in targets if t.split(".")[0] == package and t != name}
        graph[name] = edges
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.mark.parametrize("package", OURS)
def test_no_import_cycles_inside_a_package(package):
    """No two modules of a package import each other, directly or through others (lazy imports count:
    a cycle hidden in a function is still a cycle)."""
    assert _cycles(import_graph(package)) == []


def test_the_cycle_check_finds_a_cycle():
    assert _cycles({"a.x": {"a.y"}, "a.y": {"a.z"}, "a.z": {"a.x"}, "a.w": {"a.x"}}) == [
        ["a.x", "a.y", "a.z"]
    ]
