"""DESIGN.md layering: perception <- precrash_env <- policies <- benchmarks <- precrash_cli, checked by import-linter."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_linter_contracts_hold():
    out = subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command as c; sys.exit(c())"],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    assert len(contracts) >= 1 and f"{len(contracts)} kept, 0 broken" in out.stdout  # every contract was checked


def test_perception_imports_without_the_env():
    code = "import sys, perception, perception.sensors, perception.types; " \
           "sys.exit(any(m.split('.')[0] in ('precrash_env', 'policies') for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


def test_no_module_imports_another_modules_private_names():
    import ast

    packages = ("perception", "precrash_env", "policies", "precrash_cli", "benchmarks")
    found = []
    for root in (*packages, "examples"):
        for path in sorted((ROOT / root).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in packages:
                    found += [f"{path.relative_to(ROOT)}:{node.lineno} {node.module}.{a.name}" for a in node.names
                              if a.name.startswith("_") and not a.name.startswith("__")]
    assert found == []
