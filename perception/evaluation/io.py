"""Evaluation results as JSON (format "precrash-evaluation-metrics", version 1) and per-frame rows as CSV, both
written atomically."""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

from perception.atomic import atomic_path, new_file_mode, write_text_atomic  # noqa: F401  (re-exported)
from perception.evaluation.metrics import EvaluationResult

__all__ = ["METRICS_FORMAT", "METRICS_FORMAT_VERSION", "atomic_path", "new_file_mode", "read_json", "write_csv", "write_json",
           "write_text_atomic"]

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


def _csv_cell(value: Any) -> Any:
    if hasattr(value, "item") and callable(value.item):
        value = value.item()
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)  # empty for NaN (read back as NaN); repr round-trips
    return value


def write_csv(path: str | os.PathLike[str], columns: Mapping[str, Any]) -> Path:
    """Write equal-length columns ({name: sequence}, e.g. `EvaluationResult.frame_table`) as a CSV with a header
    row, atomically; returns the path. Floats are written to round-trip, NaN as an empty cell."""
    if not isinstance(columns, Mapping) or not columns:
        raise ValueError("columns must be a non-empty mapping of names to sequences")
    lengths = {name: len(values) for name, values in columns.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"columns must have equal lengths, got {lengths}")
    names = [str(name) for name in columns]
    if any("\n" in n or "\r" in n for n in names):
        raise ValueError(f"column names must be single-line, got {names}")

    def write(fh: TextIO) -> None:
        out = csv.writer(fh)
        out.writerow(names)
        out.writerows(zip(*([_csv_cell(v) for v in values] for values in columns.values())))

    return write_text_atomic(path, write)


def write_json(path: str | os.PathLike[str], results: EvaluationResult | Mapping[str, EvaluationResult],
               meta: Mapping[str, Any] | None = None) -> Path:
    """Write one result or {name: result} (e.g. per algorithm) plus `meta` atomically; returns the path."""
    if isinstance(results, EvaluationResult):
        results = {"result": results}
    if not all(isinstance(r, EvaluationResult) for r in results.values()):
        raise TypeError("results must be an EvaluationResult or a mapping of names to EvaluationResult")
    payload = {"format": METRICS_FORMAT, "format_version": METRICS_FORMAT_VERSION, "meta": dict(meta or {}),
               "results": {name: r.to_dict() for name, r in results.items()}}
    return write_text_atomic(path, lambda fh: json.dump(_clean(payload), fh, indent=1, allow_nan=False))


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
