"""DESIGN.md layering: perception <- precrash_env <- policies <- precrash_cli, checked by import-linter."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_linter_contracts_hold():
    out = subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command as c; sys.exit(c())"],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 kept, 0 broken" in out.stdout


def test_perception_imports_without_the_env():
    code = "import sys, perception, perception.sensors, perception.types; " \
           "sys.exit(any(m.split('.')[0] in ('precrash_env', 'policies') for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0
