"""Gymnasium pre-crash environments; importing this package registers the ids.

The ids are registered with string entry points, so importing the package (or any light module of it,
such as `precrash_env.observation`) does not import the environments, the radar and its compiled kernels;
`gym.make` and `ENV_IDS` / `PreCrashEnv` do, on first use.
"""

from gymnasium.envs.registration import register, registry

#: every id and its class in precrash_env.envs (the one list; `ENV_IDS` maps the ids to the classes)
ENV_CLASS_NAMES = {
    "PreCrash-Overlap-v0": "OverlapEnv",
    "PreCrash-Passing-v0": "PassingEnv",
    "PreCrash-Crossing-v0": "CrossingEnv",
    "PreCrash-Sudden-v0": "SuddenEnv",
    "PreCrash-Evasive-v0": "EvasiveEnv",
    "PreCrash-Mixed-v0": "MixedEnv",
}

for _id, _name in ENV_CLASS_NAMES.items():
    if _id not in registry:
        register(id=_id, entry_point=f"precrash_env.envs:{_name}")


def __getattr__(name: str):
    if name in ("ENV_IDS", "PreCrashEnv"):
        from precrash_env import envs

        return getattr(envs, name)
    raise AttributeError(f"module 'precrash_env' has no attribute {name!r}")


__all__ = ["ENV_CLASS_NAMES", "ENV_IDS", "PreCrashEnv"]
