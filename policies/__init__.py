"""Restraint-activation policies and the evaluation harness (time-to-trigger versus perception)."""

from policies.rules import TTCThresholdPolicy

__all__ = ["TTCThresholdPolicy"]
