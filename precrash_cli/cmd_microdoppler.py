"""Micro-Doppler commands: `precrash variants`, `precrash report wheels`, `precrash report distribution`,
`precrash bench microdoppler`."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm


def _check_input(path: str, command: str) -> None:
    if not os.path.isfile(path):
        raise SystemExit(f"precrash {command}: no such dataset file {path!r}")


def _count_runs(path: str) -> int:
    """Runs in a dataset (header checked by open_info first), for the progress bar total."""
    import h5py

    from perception.datasets.h5 import open_info

    open_info(path)
    with h5py.File(path, "r") as f:
        return len(f["runs"])


def cmd_variants(args: argparse.Namespace) -> int:
    """Write the four databases (native, wheel, wheelext, chassis) of one recorded dataset."""
    from perception.datasets.h5 import (
        DatasetError,
        Run,
        iter_runs,
        open_info,
        write_runs,
    )
    from perception.microdoppler import VARIANTS, make_variant
    from perception.microdoppler_report import extract_run
    from perception.sensors import get_sensor

    _check_input(args.data, "variants")
    try:
        info = open_info(args.data)
        sensor = get_sensor(info["sensor"])
        out_dir = Path(args.out_dir)
        if out_dir.exists() and not out_dir.is_dir():
            raise SystemExit(f"precrash variants: --out-dir {args.out_dir!r} is a file, not a directory")
        out_dir.mkdir(parents=True, exist_ok=True)
        prefix = args.prefix or info["sensor"]
        targets = {v: out_dir / f"{prefix}_{v}.h5" for v in VARIANTS}
        if Path(args.data).resolve() in {p.resolve() for p in targets.values()}:
            raise SystemExit("precrash variants: an output file would overwrite the input; choose another --out-dir")
        # pass 1: one extraction per frame, kept as the wheel mask and the chassis Doppler
        wheel_masks: dict[int, list[np.ndarray]] = {}
        chassis: dict[int, list[np.ndarray]] = {}
        n_runs = _count_runs(args.data)
        for run in tqdm(iter_runs(args.data), total=n_runs, desc="wheel extraction", unit="run",
                        disable=args.no_progress):
            exts = extract_run(run, sensor)
            wheel_masks[run.run_id] = [e.wheel_mask for e in exts]
            chassis[run.run_id] = [make_variant(f, "chassis", e).doppler.copy() for f, e in zip(run.frames, exts)]

        def stream(variant: str):
            for run in iter_runs(args.data):
                masks, dops = wheel_masks[run.run_id], chassis[run.run_id]
                frames = []
                for f, m, d in zip(run.frames, masks, dops):
                    data = f.data
                    if variant == "wheel":
                        data = data[m]
                    elif variant == "wheelext":
                        data = data[~m]
                    elif variant == "chassis":
                        data = data.copy()
                        data["doppler"] = d
                    frames.append(type(f)(data, f.t))
                yield Run(run.run_id, run.family, run.seed, run.scenario, run.split, run.frame_time, frames,
                          run.truth, run.truth_valid)

        for v in tqdm(VARIANTS, desc="writing variants", unit="db", disable=args.no_progress):
            write_runs(targets[v], stream(v), sensor, info["fidelity"])
    except (DatasetError, ValueError) as err:
        raise SystemExit(f"precrash variants: {err}") from None
    total = {v: 0 for v in VARIANTS}
    total["native"] = sum(int(sum(len(m) for m in masks)) for masks in wheel_masks.values())
    total["wheel"] = sum(int(sum(m.sum() for m in masks)) for masks in wheel_masks.values())
    total["wheelext"] = total["native"] - total["wheel"]
    total["chassis"] = total["native"]
    share = total["wheel"] / total["native"] if total["native"] else 0.0
    print(f"wrote {n_runs} runs x 4 databases from {args.data} (same runs, same split, format "
          f"{info['format']} v{info['format_version']}): "
          + ", ".join(f"{targets[v]} ({total[v]} detections)" for v in VARIANTS)
          + f"; wheel share {100 * share:.1f} %")
    return 0


def cmd_report_wheels(args: argparse.Namespace) -> int:
    from perception.datasets.h5 import DatasetError
    from perception.microdoppler_report import format_wheel_scores, score_wheels

    _check_input(args.data, "report wheels")
    try:
        n_runs = _count_runs(args.data)
        scores = score_wheels(args.data, progress=lambda it: tqdm(it, total=n_runs, desc="wheel extraction",
                                                                  unit="run", disable=args.no_progress))
    except DatasetError as err:
        raise SystemExit(f"precrash report wheels: {err}") from None
    print(format_wheel_scores(scores, f"wheel-point precision / recall vs simulator labels, {args.data}"
                                      " (goal: >= 0.9 both at 5-12 m in passing runs)"))
    return 0


def cmd_report_distribution(args: argparse.Namespace) -> int:
    from perception.datasets.h5 import DatasetError
    from perception.microdoppler_report import (
        EDGE_INNER_M,
        EDGE_OUTER_M,
        distribution,
        format_distribution,
        save_heatmaps,
    )

    paths = [(args.data, ("native", "wheel", "wheelext"))]
    if args.srr:
        paths.append((args.srr, ("native",)))
    dist = None
    try:
        for path, variants in paths:
            _check_input(path, "report distribution")
            n_runs = _count_runs(path)
            dist = distribution(path, variants, out=dist,
                                progress=lambda it, p=path, n=n_runs: tqdm(it, total=n, desc=f"distribution {p}",
                                                                            unit="run", disable=args.no_progress))
    except DatasetError as err:
        raise SystemExit(f"precrash report distribution: {err}") from None
    frames = ", ".join(f"{k} {v}" for k, v in dist.frames.items())
    print(f"Table I: detection distribution over the target's edges (frames with truth: {frames}; edge band "
          f"{EDGE_OUTER_M} m outside to {EDGE_INNER_M} m inside the contour)")
    print(format_distribution(dist))
    if args.png_dir:
        for p in save_heatmaps(dist, args.png_dir):
            print(f"wrote {p}")
    return 0


def cmd_bench_microdoppler(args: argparse.Namespace) -> int:
    from benchmarks.bench_microdoppler import format_results, run

    print(format_results(run(args.repeats)))
    return 0


def register(groups) -> None:
    v = groups.top.add_parser("variants", help="write the native / wheel / wheelext / chassis databases of a dataset")
    v.add_argument("data", help="recorded HDF5 dataset (precrash record)")
    v.add_argument("--out-dir", required=True, help="directory for <prefix>_<variant>.h5")
    v.add_argument("--prefix", help="file name prefix (default: the dataset's sensor, e.g. rdl)")
    v.add_argument("--no-progress", action="store_true")
    v.set_defaults(func=cmd_variants)

    w = groups.report.add_parser("wheels", help="wheel extraction precision / recall per distance interval and family")
    w.add_argument("data", help="recorded HDF5 dataset with simulator labels")
    w.add_argument("--no-progress", action="store_true")
    w.set_defaults(func=cmd_report_wheels)

    d = groups.report.add_parser("distribution", help="the paper's Table I and target-frame heatmaps")
    d.add_argument("data", help="recorded HDF5 dataset (RDL)")
    d.add_argument("--srr", help="an SRR dataset for the SRR column")
    d.add_argument("--png-dir", help="write heatmap PNGs here")
    d.add_argument("--no-progress", action="store_true")
    d.set_defaults(func=cmd_report_distribution)

    b = groups.bench.add_parser("microdoppler", help="wheel extraction time on a ~700-detection RDL frame vs DBSCAN")
    b.add_argument("--repeats", type=int, default=50)
    b.set_defaults(func=cmd_bench_microdoppler)
