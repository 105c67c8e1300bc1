"""Near-field misses of the micro-Doppler databases when the car body returns fewer points.

    python examples/sparse_body_near_field.py --data data/near_test.h5 [--keep 1 0.5 0.2] [--thresholds 0.3]
    python examples/sparse_body_near_field.py --runs 30 --seed 11000 --out /tmp/near   # records the runs first
    python examples/sparse_body_near_field.py --data data/near13.h5 --weights my.best.pt   # any checkpoint

Each labelled body detection of the car is kept with probability KEEP
(`perception.microdoppler.SparseBody`), then the frame becomes the Native, Chassis or WheelExt database.
The detector (default: the shipped rdl weights, trained on native data at the simulation's full body
density; `train-detector --sparse-body-p` trains on thinned bodies too) runs once per database and KEEP (`operating_curve`), and prints per score threshold the false negatives over all frames
and in the near field (< 5 m), with the paired bootstrap interval over runs of Chassis - Native there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from perception.complexyolo import ComplexYOLODetector
from perception.complexyolo.detector import pretrained_path
from perception.complexyolo.evaluate import operating_curve
from perception.datasets.h5 import read_runs
from perception.evaluation import paired_difference
from perception.microdoppler import SparseBody
from precrash_env.recording import record

DATABASES = ("native", "chassis", "wheelext")


def detector(weights: str, variant: SparseBody) -> ComplexYOLODetector:
    """A checkpoint file, else the shipped weights of that name (the CLI's rule)."""
    path = weights if Path(weights).is_file() else pretrained_path(weights)
    return ComplexYOLODetector.from_checkpoint(path, variant=variant)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", help="a recording with simulator labels (default: record random-poses-near runs)")
    p.add_argument("--runs", type=int, default=30, help="runs to record when --data is not given")
    p.add_argument("--seed", type=int, default=11000, help="recording seed when --data is not given")
    p.add_argument("--out", default="/tmp/precrash-sparse-body", help="folder for the recording")
    p.add_argument("--keep", type=float, nargs="+", default=[1.0, 0.5, 0.2], help="body fractions kept")
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.2, 0.3, 0.4], help="score thresholds")
    p.add_argument("--bootstrap", type=int, default=2000, help="resamples of the runs for the intervals")
    p.add_argument("--weights", default="rdl", help="shipped weights name or checkpoint path")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.data is None:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        data = record("random-poses-near", "rdl", "signal", args.runs, Path(args.out) / "near.h5", seed=args.seed,
                      progress=False)
    else:
        data = args.data
    runs = read_runs(data)
    print(f"{len(runs)} runs of {data}, weights {args.weights}; FN all frames / near field (< 5 m); Chassis - Native: near-field FN "
          f"points, 95 % paired interval over runs ({args.bootstrap} resamples)")
    print(f"{'keep':>5s} {'score':>5s} {'native':>9s} {'chassis':>9s} {'wheelext':>9s}  chassis - native")
    for keep in args.keep:
        curves = {db: operating_curve(detector(args.weights, SparseBody(keep, db)), runs, args.thresholds)
                  for db in DATABASES}
        for t in sorted(args.thresholds):
            res = {db: curves[db][t] for db in DATABASES}
            cells = " ".join(f"{r.total().fn:>4d} / {r.by_interval()['I3'].fn:<3d}" for r in res.values())
            lo, hi = paired_difference(res["native"], res["chassis"], n=args.bootstrap, interval="I3")["fn_rate"]
            print(f"{keep:5.2f} {t:5.2f} {cells}  {100 * lo:+.2f} .. {100 * hi:+.2f}", flush=True)


if __name__ == "__main__":
    main()
