"""One registry of activation policies: built-in rules, shipped tuned rules and learned policies, and files.

`load_policy(name_or_path)` returns an object with `reset()` and SB3's
`predict(obs, state=None, episode_start=None, deterministic=True)`:

- a name of `policy_names()` (shipped files live in `policies/shipped/`, each with the
  command and seeds that rebuild it in its metadata);
- a rule file (`.json`, `precrash tune-rule`), a stopping policy (`.json`, `precrash train-stopping`),
  a training run directory
  (`precrash train-policy --out DIR`) or a bare SB3 model `.zip`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from policies.rules import HindsightPolicy, IdlePolicy, TTCThresholdPolicy

SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"


@dataclass(frozen=True)
class PolicyEntry:
    load: Callable[[], Any]
    doc: str


def _shipped_rule(name: str) -> Callable[[], Any]:
    return lambda: TTCThresholdPolicy.load(_shipped_file(f"{name}.json"))


def _shipped_run(name: str) -> Callable[[], Any]:
    def load() -> Any:
        from policies.learned import load_learned

        return load_learned(_shipped_file(name))

    return load


def _shipped_stopping(name: str) -> Callable[[], Any]:
    def load() -> Any:
        from policies.stopping import StoppingPolicy

        return StoppingPolicy.load(_shipped_file(f"{name}.json"))

    return load


def _shipped_file(name: str) -> Path:
    path = SHIPPED_DIR / name
    if not path.exists():
        raise FileNotFoundError(f"the shipped policy file {path} is missing; rebuild it with the command in "
                                f"docs/policies.md")
    return path


_REGISTRY: dict[str, PolicyEntry] = {
    "idle": PolicyEntry(IdlePolicy, "never activates anything (the floor)"),
    "ttc": PolicyEntry(TTCThresholdPolicy, "TTC rule with its defaults: reversible < 1.0 s, fire < 0.25 s, 2 frames"),
    "hindsight": PolicyEntry(HindsightPolicy, "upper bound, not causal: fires 0.25 s before the known contact"),
    "ttc-tuned-mixed-oracle": PolicyEntry(_shipped_rule("ttc-tuned-mixed-oracle"),
                                          "TTC rule tuned on PreCrash-Mixed-v0, oracle perception, srr"),
    "ttc-tuned-mixed-imm-eot": PolicyEntry(_shipped_rule("ttc-tuned-mixed-imm-eot"),
                                           "TTC rule tuned on PreCrash-Mixed-v0, imm-eot perception, srr"),
    # the learned policies: the best on validation of the two learners (docs/policies.md)
    "rl-mixed-oracle": PolicyEntry(_shipped_stopping("rl-mixed-oracle"),
                                   "fire timing fitted by policy iteration for optimal stopping on a bank of "
                                   "PreCrash-Mixed-v0, oracle perception, srr"),
    "rl-mixed-imm-eot": PolicyEntry(_shipped_stopping("rl-mixed-imm-eot"),
                                    "fire timing fitted by policy iteration for optimal stopping on a bank of "
                                    "PreCrash-Mixed-v0, imm-eot perception, srr"),
    "ppo-mixed-oracle": PolicyEntry(_shipped_run("ppo-mixed-oracle"),
                                    "MaskablePPO trained on PreCrash-Mixed-v0, oracle perception, srr"),
    "ppo-mixed-imm-eot": PolicyEntry(_shipped_run("ppo-mixed-imm-eot"),
                                     "MaskablePPO trained on PreCrash-Mixed-v0, imm-eot perception (bank), srr"),
}
ALIASES = {"never": "idle", "ttc-default": "ttc"}


def policy_names() -> list[str]:
    """Every registered policy name (aliases not included)."""
    return list(_REGISTRY)


def policy_doc(name: str) -> str:
    return _REGISTRY[ALIASES.get(name, name)].doc


def load_policy(name_or_path: str | os.PathLike[str]) -> Any:
    """A fresh policy object for a registered name, a rule JSON, a training run directory or an SB3 zip."""
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(f"policy must be a name or a path, got {type(name_or_path).__name__}")
    key = os.fspath(name_or_path)
    key = ALIASES.get(key, key)
    if key in _REGISTRY:
        return _REGISTRY[key].load()
    path = Path(key)
    if path.suffix == ".json" and path.is_file():
        return _json_policy(path)
    if path.is_dir() or (path.suffix == ".zip" and path.is_file()):
        from policies.learned import load_learned

        return load_learned(path)
    raise ValueError(f"unknown policy {key!r}: not one of {policy_names()} (aliases {sorted(ALIASES)}), and not a "
                     f"rule or stopping-policy .json, a training run directory or an SB3 .zip that exists")


def _json_policy(path: Path) -> Any:
    """A rule (`precrash tune-rule`) or a stopping policy (`precrash train-stopping`), by the file's format."""
    from policies.stopping import STOPPING_FORMAT, StoppingPolicy

    try:
        payload = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not JSON ({err})") from None
    if isinstance(payload, dict) and payload.get("format") == STOPPING_FORMAT:
        return StoppingPolicy.from_json(payload, str(path))
    return TTCThresholdPolicy.from_json(payload, str(path))
