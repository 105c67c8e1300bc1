"""The command line starts without the heavy stack: `precrash --help` and argument errors import neither the
compiled radar kernels (numba), nor torch, nor the simulator; `import precrash_env` registers the ids alone."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numba", "torch", "highway_env", "pymunk", "sklearn", "stable_baselines3", "perception.radar")


def _loaded_after(code: str) -> list[str]:
    probe = f"{code}\nimport sys\nprint(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r} " \
            f"or m in {HEAVY!r})))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_the_parser_is_built_without_the_heavy_stack():
    assert _loaded_after("from precrash_cli.main import build_parser\nbuild_parser()") == []


def test_help_prints_every_command_family():
    out = subprocess.run([sys.executable, "-m", "precrash_cli.main", "--help"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    for command in ("demo", "study", "train-stopping", "train-detector", "eval-tracker", "variants", "bench"):
        assert command in out


def test_importing_the_package_registers_the_ids_and_loads_the_envs_on_first_use():
    assert _loaded_after("import precrash_env, gymnasium as gym\nassert 'PreCrash-Mixed-v0' in gym.registry") == []
    heavy = _loaded_after("import precrash_env\nprecrash_env.ENV_IDS")
    assert "numba" in heavy and "highway_env" in heavy  # ENV_IDS holds the classes: the envs are imported
