"""Evaluation results as JSON: format "precrash-evaluation-metrics", version 1, written atomically."""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from perception.evaluation.metrics import EvaluationResult

__all__ = ["METRICS_FORMAT", "METRICS_FORMAT_VERSION", "read_json", "write_json"]

METRICS_FORMAT = "precrash-evaluation-metrics"
METRICS_FORMAT_VERSION = 1


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN / inf
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and callable(value.item):
        return _clean(value.item())
    return value


def write_json(path: str | os.PathLike[str], results: EvaluationResult | Mapping[str, EvaluationResult],
               meta: Mapping[str, Any] | None = None) -> Path:
    """Write one result or {name: result} (e.g. per algorithm) plus `meta` atomically; returns the path."""
    if isinstance(results, EvaluationResult):
        results = {"result": results}
    if not all(isinstance(r, EvaluationResult) for r in results.values()):
        raise TypeError("results must be an EvaluationResult or a mapping of names to EvaluationResult")
    payload = {"format": METRICS_FORMAT, "format_version": METRICS_FORMAT_VERSION, "meta": dict(meta or {}),
               "results": {name: r.to_dict() for name, r in results.items()}}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(_clean(payload), fh, indent=1, allow_nan=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a file written by `write_json`; ValueError naming the path when it is not one (or is newer)."""
    try:
        with open(path) as fh:
            payload = json.load(fh)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{os.fspath(path)}: not a valid JSON evaluation file (truncated?): {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != METRICS_FORMAT:
        raise ValueError(f"{os.fspath(path)}: not a {METRICS_FORMAT!r} file")
    version = payload.get("format_version")
    if not isinstance(version, int) or version > METRICS_FORMAT_VERSION or version < 1:
        raise ValueError(f"{os.fspath(path)}: format_version {version!r} not supported "
                         f"(this reader knows up to {METRICS_FORMAT_VERSION})")
    return payload
