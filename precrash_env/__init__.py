"""Gymnasium pre-crash environments; importing this package registers the ids."""

from gymnasium.envs.registration import register, registry

from precrash_env.envs import ENV_IDS, PreCrashEnv

for _id, _cls in ENV_IDS.items():
    if _id not in registry:
        register(id=_id, entry_point=f"precrash_env.envs:{_cls.__name__}")

__all__ = ["ENV_IDS", "PreCrashEnv"]
