"""`precrash train-detector` and `precrash bench detector` (ComplexYOLO on radar BEV images)."""

from __future__ import annotations

import argparse

__all__ = ["register"]


def cmd_train_detector(args: argparse.Namespace) -> int:
    from perception.complexyolo.checkpoint import CheckpointError
    from perception.complexyolo.train import TrainOptions, train
    from perception.datasets.h5 import DatasetError

    if args.threads is not None:
        if args.threads < 1:
            raise SystemExit(f"precrash train-detector: --threads must be >= 1, got {args.threads}")
        import torch

        torch.set_num_threads(args.threads)
    try:
        options = TrainOptions(preset=args.preset, dilation=args.dilation, epochs=args.epochs,
                               batch_size=args.batch_size, lr=args.lr, seed=args.seed, val_every=args.val_every,
                               val_frames=args.val_frames, train_frames=args.train_frames)
        result = train(args.data, args.out, options, resume=args.resume, progress=not args.no_progress)
    except (ValueError, FileNotFoundError, CheckpointError, DatasetError) as err:
        raise SystemExit(f"precrash train-detector: {err}") from None
    last = result["history"][-1] if result["history"] else {}
    if "val_rmse_x_m" in last:
        print(f"validation after epoch {last['epoch']}: RMSE x {last['val_rmse_x_m']:.3f} m, "
              f"y {last['val_rmse_y_m']:.3f} m, heading {last['val_rmse_heading_deg']:.2f} deg, "
              f"speed {last['val_rmse_speed_kmh']:.2f} km/h, FN {last['val_fn']} of {last['val_gt']} "
              f"({100 * last['val_fn_rate']:.1f} %), FP {last['val_fp']}")
    print(f"wrote {args.out}")
    return 0


def cmd_bench_detector(args: argparse.Namespace) -> int:
    from benchmarks.bench_detector import format_results, run

    print(format_results(run(repeats=args.repeats, paper=not args.no_paper, train_steps=args.train_steps, threads=args.threads)))
    return 0


def register(groups) -> None:
    t = groups.top.add_parser("train-detector", help="train ComplexYOLO on a recorded HDF5 dataset")
    t.add_argument("--data", required=True, help="HDF5 runs from `precrash record`, e.g. data/rdl.h5")
    t.add_argument("--preset", default="small", choices=["small", "paper"])
    t.add_argument("--dilation", type=int, default=3, help="radar-image dilation size (1 = none)")
    t.add_argument("--epochs", type=int, default=10)
    t.add_argument("--out", default="ckpt.pt", help="checkpoint written (atomically) after every epoch")
    t.add_argument("--resume", help="checkpoint to continue from")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--batch-size", type=int, default=8)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--val-every", type=int, default=1, help="validate on the test runs every N epochs")
    t.add_argument("--val-frames", type=int, default=400, help="test frames per validation (0 = all)")
    t.add_argument("--train-frames", type=int, default=0, help="training frames drawn per epoch (0 = all)")
    t.add_argument("--threads", type=int, help="torch threads (default: torch's own; 1 is as fast on a busy 2-core CPU)")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train_detector)

    b = groups.bench.add_parser("detector", help="ComplexYOLO inference ms per 416x416 frame and training frames/s")
    b.add_argument("--repeats", type=int, default=20)
    b.add_argument("--train-steps", type=int, default=5, help="timed training steps (batch 8)")
    b.add_argument("--threads", type=int, default=1, help="torch threads (1: robust on a shared CPU)")
    b.add_argument("--no-paper", action="store_true", help="skip the (slow) paper preset")
    b.set_defaults(func=cmd_bench_detector)
