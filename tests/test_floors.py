"""The floors of the house: each package imports only the ones below it.

sil (ground floor) < sysid < autopilot < tuner < qpsil (the command line).
The autopilot may use sysid's pure signal generators; sysid never imports
the autopilot (closed-loop simulation, which needs the autopilot's PID,
lives in tuner). Checked on the source, imports inside functions included.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ALLOWED = {
    "sil": {"sil"},
    "sysid": {"sil", "sysid"},
    "autopilot": {"sil", "sysid", "autopilot"},
    "tuner": {"sil", "sysid", "autopilot", "tuner"},
    "qpsil": {"sil", "sysid", "autopilot", "tuner", "qpsil"},
}
OURS = set(ALLOWED)


def _imports(path: Path):
    tree = ast.parse(path.read_text(), str(path))
    pkg = path.relative_to(ROOT).parts[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: inside the same package
                yield node.lineno, pkg
            elif node.module:
                yield node.lineno, node.module.split(".")[0]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_lower_floors(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, top in _imports(path):
            if top in OURS and top not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    assert not bad, "\n".join(bad)


def test_autopilot_uses_only_sysid_signals():
    for path in sorted((ROOT / "autopilot").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sysid"):
                assert node.module in ("sysid.signals", "sysid.errors"), f"{path}: {node.module}"


def test_the_supervisor_imports_no_process_module():
    src = (ROOT / "sil" / "supervisor.py").read_text()
    for mod in ("sil.flight", "sil.logger", "autopilot"):
        assert f"import {mod}" not in src and f"from {mod}" not in src
