"""Restraint-activation policies (rules, tuned rules, learned) and the evaluation harness.

`load_policy(name_or_path)` / `policy_names()` are the registry (`policies.registry`);
`policies.evaluate` runs episodes and summarises them, `policies.offline` scores a policy
on a perception bank, `policies.tune` tunes the TTC rule, `policies.rl` trains with SB3.
"""

from policies.registry import load_policy, policy_names
from policies.rules import HindsightPolicy, IdlePolicy, TTCThresholdPolicy

__all__ = ["HindsightPolicy", "IdlePolicy", "TTCThresholdPolicy", "load_policy", "policy_names"]
