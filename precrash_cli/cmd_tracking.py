"""`precrash eval-tracker` (trackers on a recorded dataset, tables like the paper's) and `precrash bench tracking`."""

from __future__ import annotations

import argparse
import os
import time

TRACKERS = ("standard", "imm-eot")


def cmd_eval_tracker(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from perception.datasets.h5 import iter_runs, open_info
    from perception.evaluation import (
        RunEgoMotion,
        evaluate_sequences,
        format_bootstrap,
        format_comparison_table,
        format_interval_table,
        format_run_table,
        frame_tables_of_runs,
        perceive_run,
        plot_trajectories,
        write_csv,
        write_json,
    )
    from perception.sensors import get_sensor
    from perception.tracking import IMMEOTTracker, StandardTracker

    if not os.path.isfile(args.data):
        raise SystemExit(f"--data: no such file {args.data!r} (record one with `precrash record`)")
    if args.gate <= 0:
        raise SystemExit(f"--gate must be > 0 m, got {args.gate}")
    if args.bootstrap is not None and args.bootstrap < 10:
        raise SystemExit(f"--bootstrap must be >= 10 resamples, got {args.bootstrap}")
    info = open_info(args.data)
    sensor = get_sensor(info["sensor"])
    names = list(TRACKERS) if args.tracker == "both" else [args.tracker]
    runs = [r for r in iter_runs(args.data) if args.split == "all" or r.split == args.split]
    if args.max_runs is not None:
        runs = runs[:args.max_runs]
    if not runs:
        raise SystemExit(f"{args.data}: no runs in split {args.split!r}")
    classes = {"standard": StandardTracker, "imm-eot": IMMEOTTracker}
    results, timing = {}, {}
    for name in names:
        t0 = time.perf_counter()
        seqs = []
        for r in tqdm(runs, desc=name, unit="run", disable=args.no_progress):
            feed = RunEgoMotion(r)
            seqs.append(perceive_run(classes[name](sensor, ego_motion=feed if feed.moving else None), r, ego=feed))
        timing[name] = (time.perf_counter() - t0) / sum(r.n_frames for r in runs)
        results[name] = evaluate_sequences(seqs, gate=args.gate, heading_mode=args.heading_mode)
    head = (f"{args.data}: sensor {info['sensor']}, {len(runs)} runs ({args.split}), gate {args.gate:g} m, "
            f"heading {args.heading_mode}")
    print(head + "\n")
    print(format_interval_table(results, by_family=True,
                                title="RMSE and false negatives by distance interval (paper Table III shape)"))
    for name, res in results.items():
        print()
        print(format_run_table(res, title=f"{name}: per run (paper Table II shape)"))
    if len(results) > 1:
        print()
        print(format_comparison_table(results, by="family", title="per family (paper Table V shape)"))
        print()
        print(format_comparison_table(results, by="run", title="per run (paper Table V shape)"))
    print()
    for name, res in results.items():
        init = res.initialised_metrics()
        settle = [v for v in res.settling_frames().values() if v is not None]
        med = sorted(settle)[len(settle) // 2] if settle else None
        print(f"{name}: once initialised RMSE x {init.rmse_x:.2f} m, y {init.rmse_y:.2f} m; "
              f"median settling {med} frames; {timing[name] * 1e3:.2f} ms per frame")
    if args.bootstrap:
        print()
        print(format_bootstrap(results, n=args.bootstrap, reference=names[0] if len(names) > 1 else None))
    if args.json:
        write_json(args.json, results, meta={"data": os.fspath(args.data), "sensor": info["sensor"],
                                             "split": args.split, "runs": len(runs)})
        print(f"wrote {args.json}")
    if args.frames_csv:
        columns = frame_tables_of_runs(results, runs, name="tracker")
        write_csv(args.frames_csv, columns)
        print(f"wrote {args.frames_csv} ({len(columns['frame'])} truth frames: one row per frame and tracker)")
    if args.plots:
        for name, res in results.items():
            path = plot_trajectories(res, os.path.join(args.plots, f"trajectories_{name}.png"),
                                     title=f"{name}: reference (dashed), estimated centre (triangles)")
            print(f"wrote {path}")
    return 0


def cmd_bench_tracking(args: argparse.Namespace) -> int:
    from benchmarks.bench_tracking import format_rows, run

    print(format_rows(run(args.frames, args.repeats)))
    return 0


def register(groups) -> None:
    p = groups.top.add_parser("eval-tracker", help="run StandardTracker / IMMEOTTracker on a dataset, print tables")
    p.add_argument("--data", required=True, help="HDF5 dataset from `precrash record`, e.g. data/srr.h5")
    p.add_argument("--tracker", choices=[*TRACKERS, "both"], default="both")
    p.add_argument("--split", choices=["test", "train", "all"], default="all")
    p.add_argument("--gate", type=float, default=2.5, help="matching gate on centre distance, m")
    p.add_argument("--heading-mode", choices=["full", "axial"], default="full",
                   help="heading error over 360 deg (full) or modulo 180 deg (axial)")
    p.add_argument("--max-runs", type=int, default=None)
    p.add_argument("--json", help="write the metrics as JSON (atomic)")
    p.add_argument("--plots", help="directory for trajectory PNGs (paper Fig. 12 style)")
    p.add_argument("--frames-csv", metavar="PATH",
                   help="write every ground-truth frame of every tracker as a CSV row: matched or not, the errors, "
                        "the car's detections in the recorded frame (`perception.evaluation.frame_tables_of_runs`)")
    p.add_argument("--bootstrap", type=int, metavar="N",
                   help="also print 95 %% intervals of every metric from N resamples of the runs, and the paired "
                        "differences of the trackers (`perception.evaluation.bootstrap`; e.g. 2000)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_eval_tracker)
    b = groups.bench.add_parser("tracking", help="IMM-EOT update time per frame vs StandardTracker and DBSCAN")
    b.add_argument("--frames", type=int, default=40)
    b.add_argument("--repeats", type=int, default=3)
    b.set_defaults(func=cmd_bench_tracking)
