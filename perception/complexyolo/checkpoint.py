"""ComplexYOLO checkpoints: format "precrash-complexyolo", version 1.

A checkpoint is a plain dict (torch.save) of tensors, numbers, strings, lists and dicts,
so it loads with ``torch.load(weights_only=True)`` (no pickled code)::

    format, format_version, model_config (ModelConfig.to_dict), bev (BEVConfig fields),
    dilation, model (state_dict), velocity (state_dict of VelocityMLP),
    detect (score_threshold, nms_iou, max_candidates), train (epoch, history, options,
    optimizer state for resuming; absent in shipped weights)

Writing is atomic (`perception.atomic.atomic_path`).
"""

from __future__ import annotations

import math
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from perception.atomic import atomic_path

__all__ = ["FORMAT", "FORMAT_VERSION", "MAX_SHIPPED_BYTES", "CheckpointError", "export_weights", "load_checkpoint",
           "save_checkpoint"]

FORMAT = "precrash-complexyolo"
FORMAT_VERSION = 1
MAX_SHIPPED_BYTES = 20_000_000  # shipped weights must stay small (package data)
_REQUIRED = ("model_config", "bev", "dilation", "model", "velocity", "detect")


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, truncated, of another format or of a newer version."""


def save_checkpoint(path: str | os.PathLike[str], payload: dict[str, Any]) -> Path:
    """Write `payload` plus the format header to `path` atomically; returns the path."""
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    target = Path(path)
    data = {"format": FORMAT, "format_version": FORMAT_VERSION, **payload}
    with atomic_path(target) as tmp:
        torch.save(data, tmp)
    return target


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check a checkpoint (weights_only=True). Raises FileNotFoundError when absent,
    CheckpointError (a ValueError) naming the path for any corrupt or foreign file."""
    spath = os.fspath(path)
    if not os.path.isfile(spath):
        raise FileNotFoundError(f"no ComplexYOLO checkpoint at {spath}")
    try:
        data = torch.load(spath, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError, OSError) as exc:
        raise CheckpointError(f"{spath}: not a readable ComplexYOLO checkpoint (truncated or corrupt?): {exc}") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        fmt = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{spath}: format is {fmt!r}, expected {FORMAT!r}")
    version = data.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise CheckpointError(f"{spath}: invalid format_version {version!r}")
    if version > FORMAT_VERSION:
        raise CheckpointError(f"{spath}: format_version {version} is newer than this reader ({FORMAT_VERSION})")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"{spath}: checkpoint lacks {missing}")
    problem = _geometry_problem(data)
    if problem:
        raise CheckpointError(f"{spath}: {problem}")
    return data


MAX_BEV_SIDE = 4096  # px: a larger image is no radar BEV of this package (and would exhaust memory)
MAX_ROI_M = 1000.0
MAX_DILATION = 31


def _real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _geometry_problem(ck: dict[str, Any]) -> str | None:
    """What is wrong with a checkpoint's geometry and settings fields, checked (types first, then bounds)
    before anything is built from them; None when they are fine."""
    for key in ("model_config", "bev", "detect", "model", "velocity"):
        if not isinstance(ck[key], dict):
            return f"{key} must be a dict, got {type(ck[key]).__name__}"
    bev = ck["bev"]
    roi, size = bev.get("roi"), bev.get("size")
    if not (isinstance(roi, (list, tuple)) and len(roi) == 2 and all(_real(v) and 0 < v <= MAX_ROI_M for v in roi)):
        return f"bev['roi'] must be two extents in (0, {MAX_ROI_M:g}] m, got {roi!r}"
    if not (isinstance(size, (list, tuple)) and len(size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and 8 <= v <= MAX_BEV_SIDE for v in size)):
        return f"bev['size'] must be two ints in [8, {MAX_BEV_SIDE}] px, got {size!r}"
    if "doppler_max" in bev and not (_real(bev["doppler_max"]) and bev["doppler_max"] > 0):
        return f"bev['doppler_max'] must be a finite number > 0, got {bev['doppler_max']!r}"
    rcs = bev.get("rcs_range")
    if rcs is not None and not (isinstance(rcs, (list, tuple)) and len(rcs) == 2 and all(_real(v) for v in rcs)
                                and rcs[0] < rcs[1]):
        return f"bev['rcs_range'] must be [low, high] dBsm with low < high, got {rcs!r}"
    d = ck["dilation"]
    if not (isinstance(d, int) and not isinstance(d, bool) and 1 <= d <= MAX_DILATION and d % 2 == 1):
        return f"dilation must be an odd int in [1, {MAX_DILATION}], got {d!r}"
    return None


def export_weights(checkpoint: str | os.PathLike[str], out: str | os.PathLike[str]) -> tuple[Path, int]:
    """Write `checkpoint` without its optimizer state (shippable weights, atomically).

    Keeps the training history, epoch and options for provenance. Returns (path, bytes);
    ValueError when the result exceeds `MAX_SHIPPED_BYTES`.
    """
    ck = load_checkpoint(checkpoint)
    payload = {k: v for k, v in ck.items() if k not in ("format", "format_version")}
    if "train" in payload:
        payload["train"] = {k: v for k, v in payload["train"].items() if k != "optimizer"}
    path = save_checkpoint(out, payload)
    size = path.stat().st_size
    if size > MAX_SHIPPED_BYTES:
        path.unlink()
        raise ValueError(f"exported weights are {size} bytes, more than {MAX_SHIPPED_BYTES}: use the small preset")
    return path, size
