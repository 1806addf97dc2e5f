"""The mocks share nothing with the code they test: no module under ``sitl_mocks/`` imports ``gcs`` or ``planner``."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN = ("gcs", "planner", "tests", "bench")


def forbidden_imports(source: str) -> list[str]:
    """Every import in ``source`` (at any depth, also inside functions) of a forbidden top-level package."""
    found = []
    for node in ast.walk(ast.parse(source)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            names = [str(node.args[0].value)]
        found += [f"line {node.lineno}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    return found


def test_no_mock_module_imports_the_gcs_or_the_planner() -> None:
    files = sorted((ROOT / "sitl_mocks").rglob("*.py"))
    assert len(files) >= 6
    bad = {str(f.relative_to(ROOT)): hits for f in files if (hits := forbidden_imports(f.read_text()))}
    assert not bad, bad


def test_the_import_walk_catches_each_form() -> None:
    assert forbidden_imports("import gcs.mavlink.items") == ["line 1: gcs.mavlink.items"]
    assert forbidden_imports("def f():\n    from planner.model import Plan") == ["line 2: planner.model"]
    assert forbidden_imports("import importlib\nimportlib.import_module('gcs.mavlink')") == ["line 2: gcs.mavlink"]
    assert forbidden_imports("from sitl_mocks.wire import Codec\nimport pymavlink") == []


def test_importing_every_mock_module_loads_neither_package() -> None:
    """Also what the modules pull in at run time: a fresh interpreter, then a look at sys.modules."""
    modules = [f"sitl_mocks.{p.stem}" for p in sorted((ROOT / "sitl_mocks").glob("*.py")) if p.stem != "__init__"]
    code = (f"import sys\nfor m in {modules!r}: __import__(m)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('gcs', 'planner'))\n"
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"loaded: {out.stdout.strip()}"
