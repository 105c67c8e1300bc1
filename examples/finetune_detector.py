"""Fine-tune the shipped ComplexYOLO weights on your own recordings, then compare before and after.

    python examples/finetune_detector.py [--runs 12] [--epochs 2] [--frames 200] [--out /tmp/precrash-finetune]

Records a small paper-rdl dataset at detection fidelity, starts a training run from the shipped
`rdl` weights (`train(..., init=...)`: fresh optimizer, epoch 1; bfloat16 autocast for speed on
CPUs with AMX / AVX512-BF16) and evaluates both detectors on the held-out runs of that dataset.
The defaults take about a minute on two cores; the README's commands are the full-size recipe.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from perception.complexyolo import ComplexYOLODetector
from perception.complexyolo.detector import pretrained_path
from perception.complexyolo.evaluate import evaluate_detector
from perception.complexyolo.train import TrainOptions, best_path, train
from perception.datasets.h5 import read_runs
from precrash_env.recording import record


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=12, help="recorded runs (70/30 train/test split)")
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--frames", type=int, default=200, help="training frames drawn per epoch")
    p.add_argument("--val-frames", type=int, default=100, help="test frames of the validation")
    p.add_argument("--out", default="/tmp/precrash-finetune", help="folder for the dataset and checkpoints")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = record("paper-rdl", "rdl", "detection", args.runs, out / "rdl.h5", seed=7000, progress=False)
    options = TrainOptions(epochs=args.epochs, train_frames=args.frames, lr=1e-4, lr_schedule="cosine",
                           val_frames=args.val_frames, val_every=args.epochs, refit_velocity=True, bf16=True)
    train(data, out / "ft.pt", options, init=pretrained_path("rdl"), progress=False, log=lambda line: None)
    test = read_runs(data, "test")
    for name, det in (("shipped rdl", ComplexYOLODetector.from_pretrained("rdl")),
                      ("fine-tuned", ComplexYOLODetector.from_checkpoint(best_path(out / "ft.pt")))):
        det.detect = dataclasses.replace(det.detect, bf16=True)
        m = evaluate_detector(det, test)[0].total()
        print(f"{name:12s} on {len(test)} test runs: RMSE x {m.rmse_x:.2f} m, y {m.rmse_y:.2f} m, "
              f"heading {m.rmse_heading_deg:.1f} deg, speed {m.rmse_speed_kmh:.2f} km/h, FN {m.fn}/{m.frames}")


if __name__ == "__main__":
    main()
