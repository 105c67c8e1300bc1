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
    return data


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
