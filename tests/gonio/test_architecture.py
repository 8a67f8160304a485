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
    if package == "rig":  # the one RAW validation that capture and analysis share
        return module == "analysis.raw_validate"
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
