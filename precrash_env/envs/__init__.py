"""One class per scenario family; each is `PreCrashEnv` with its family fixed."""

from precrash_env import ENV_CLASS_NAMES
from precrash_env.envs.base import PreCrashEnv


class OverlapEnv(PreCrashEnv):
    """Collision course, Euro NCAP overlap -100..100 % of the ego width, front or rear approach."""

    FAMILY = "overlap"


class PassingEnv(PreCrashEnv):
    """Near miss: the target passes with 0.2-2 m lateral clearance and never touches."""

    FAMILY = "passing"


class CrossingEnv(PreCrashEnv):
    """Side approach at 30-90 degrees (CCCscp-like) into the ego side."""

    FAMILY = "crossing"


class SuddenEnv(PreCrashEnv):
    """The target emerges from behind a parked occluder less than 10 m away."""

    FAMILY = "sudden"


class EvasiveEnv(PreCrashEnv):
    """The target brakes hard or swerves late: some episodes collide, some do not."""

    FAMILY = "evasive"


class MixedEnv(PreCrashEnv):
    """All families mixed, about half of the episodes collide."""

    FAMILY = "mixed"


ENV_IDS = {env_id: globals()[name] for env_id, name in ENV_CLASS_NAMES.items()}

__all__ = ["PreCrashEnv", "ENV_IDS", *[c.__name__ for c in ENV_IDS.values()]]
