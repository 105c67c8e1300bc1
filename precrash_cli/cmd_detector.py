"""`precrash train-detector`, `eval-detector`, `export-detector`, `precrash bench detector` and `bench backends`
(ComplexYOLO on radar BEV images)."""

from __future__ import annotations

import argparse
import dataclasses
import os

__all__ = ["register"]


def _set_threads(args: argparse.Namespace, name: str) -> None:
    if args.threads is not None:
        if args.threads < 1:
            raise SystemExit(f"{name}: --threads must be >= 1, got {args.threads}")
        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(args.threads)
        threadpool_limits(args.threads, user_api="blas")  # for the process: the sparse layers' BLAS products


def cmd_train_detector(args: argparse.Namespace) -> int:
    from perception.complexyolo.checkpoint import CheckpointError
    from perception.complexyolo.train import TrainOptions, train
    from perception.datasets.h5 import DatasetError

    _set_threads(args, "precrash train-detector")
    try:
        options = TrainOptions(preset=args.preset, dilation=args.dilation, epochs=args.epochs,
                               batch_size=args.batch_size, lr=args.lr, seed=args.seed, val_every=args.val_every,
                               val_frames=args.val_frames, train_frames=args.train_frames,
                               lr_schedule=args.lr_schedule, refit_velocity=args.refit_velocity, bf16=args.bf16,
                               paste_p=args.paste_p, sparse_body_p=args.sparse_body_p,
                               sparse_body_min_keep=args.sparse_body_min_keep,
                               speed_augment=not args.no_speed_augment)
        init = None if args.init is None else _weights_path(args.init, "--init")
        data = args.data[0] if len(args.data) == 1 else args.data
        result = train(data, args.out, options, resume=args.resume, progress=not args.no_progress, init=init)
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


_VARIANT_DB = {"native": "NativeDB", "chassis": "ChassisDB", "wheelext": "WheelExtDB"}


def cmd_eval_detector(args: argparse.Namespace) -> int:
    from perception.complexyolo.checkpoint import CheckpointError
    from perception.complexyolo.detector import ComplexYOLODetector
    from perception.complexyolo.evaluate import (
        evaluate_detector,
        format_operating_curve,
        format_paper_table_ii,
        format_paper_table_iii,
        format_paper_table_iv,
        format_table_iv,
        operating_curve,
        restrict,
    )
    from perception.datasets.h5 import DatasetError, open_info, read_runs
    from perception.evaluation import (
        evaluate_sequences,
        format_bootstrap,
        format_interval_table,
        format_run_table,
        frame_tables_of_runs,
        write_csv,
        write_json,
    )
    from perception.sensors import get_sensor

    name = "precrash eval-detector"
    if (args.checkpoint is None) == (args.pretrained is None):
        raise SystemExit(f"{name}: give exactly one of --checkpoint PATH or --pretrained rdl|srr")
    _set_threads(args, name)
    if args.bootstrap is not None and args.bootstrap < 10:
        raise SystemExit(f"{name}: --bootstrap must be >= 10 resamples, got {args.bootstrap}")
    if any(d < 1 or d % 2 == 0 for d in args.dilation or []):
        raise SystemExit(f"{name}: --dilation values must be odd integers >= 1, got {args.dilation}")
    try:
        info = open_info(args.data)
        runs = read_runs(args.data, None if args.split == "all" else args.split)
    except (FileNotFoundError, DatasetError, ValueError) as err:
        raise SystemExit(f"{name}: {err}") from None
    if args.family:
        runs = [r for r in runs if r.family in args.family]
    if args.max_runs:
        runs = runs[:args.max_runs]
    if not runs:
        raise SystemExit(f"{name}: {args.data} has no runs in split {args.split!r}")
    sensor = get_sensor(info["sensor"])
    detect = None
    flags = ((args.no_heading_fix, "resolve_heading", False), (args.bf16, "bf16", True),
             (args.mirror_tta, "mirror_tta", True), (args.no_ghost_filter, "suppress_ghosts", False),
             (args.no_speed_refinement, "refine_speed", False), (args.no_heading_refinement, "refine_heading", False),
             (args.no_box_refinement, "refine_box", False), (args.no_refiner_mirror, "refine_box_mirror", False))
    overrides = {field: value for given, field, value in flags if given}
    if args.score_threshold is not None:
        overrides["score_threshold"] = args.score_threshold
    if args.rotation_tta:
        overrides["rotation_tta_deg"] = tuple(args.rotation_tta)
    if args.tta_view_threshold is not None:
        overrides["tta_view_threshold"] = args.tta_view_threshold
    if args.mirror_tta_near is not None:
        overrides["mirror_tta_near"] = tuple(args.mirror_tta_near)
    if args.no_mirror_tta_near:
        overrides["mirror_tta_near"] = None
    if overrides:
        base = ComplexYOLODetector.from_checkpoint if args.checkpoint is not None else None
        try:
            ref = (base(args.checkpoint) if base else ComplexYOLODetector.from_pretrained(args.pretrained)).detect
        except (FileNotFoundError, CheckpointError, ValueError) as err:
            raise SystemExit(f"{name}: {err}") from None
        try:
            detect = dataclasses.replace(ref, **overrides)
        except ValueError as err:
            raise SystemExit(f"{name}: {err}") from None
        if args.tta_view_threshold is not None and len(detect.views()) == 1:
            raise SystemExit(f"{name}: --tta-view-threshold needs views to merge (--mirror-tta or --rotation-tta)")

    def make(variant, dilation):
        kw = dict(variant=variant, dilation=dilation, sensor=sensor, detect=detect)
        if args.checkpoint is not None:
            return ComplexYOLODetector.from_checkpoint(args.checkpoint, **kw)
        return ComplexYOLODetector.from_pretrained(args.pretrained, **kw)

    try:
        trained = make("native", None).dilation
    except (FileNotFoundError, CheckpointError, ValueError) as err:
        raise SystemExit(f"{name}: {err}") from None
    dilations = list(dict.fromkeys(args.dilation or [trained]))
    variants = list(dict.fromkeys(args.variant))
    n_frames = sum(r.n_frames for r in runs)
    print(f"{args.data}: {len(runs)} runs ({args.split}), {n_frames} frames, sensor {info['sensor']}, "
          f"fidelity {info['fidelity']}; model trained with DIL-{trained}")
    print("rule: a ground-truth frame (target inside the BEV image) without an estimate within "
          f"{args.gate:g} m (Hungarian matching) is a false negative; RMSE over matched frames; "
          "heading error wrapped to +-180 deg")
    results, seqs = {}, {}
    for d in dilations:
        for v in variants:
            label = f"{_VARIANT_DB[v]}-DIL-{d}"
            det = make(v, d)
            res, sq = evaluate_detector(det, runs, gate=args.gate)
            results[(v, d)], seqs[(v, d)] = res, sq
            t = res.total()
            # the orientation alone, front and back not told apart (a single frame often cannot)
            axial = evaluate_sequences(sq, gate=args.gate, heading_mode="axial").total().rmse_heading_deg
            print(f"{label}: RMSE x {t.rmse_x:.3f} m, y {t.rmse_y:.3f} m, heading {t.rmse_heading_deg:.2f} deg "
                  f"(modulo 180: {axial:.2f}), speed {t.rmse_speed_kmh:.2f} km/h, FN {t.fn}/{t.frames} "
                  f"({100 * t.fn_rate:.2f} %), FP {t.fp}")
    nodil = None
    if args.nodil_checkpoint:
        try:
            det = ComplexYOLODetector.from_checkpoint(args.nodil_checkpoint, variant="native", sensor=sensor,
                                                      detect=detect)
        except (FileNotFoundError, CheckpointError, ValueError) as err:
            raise SystemExit(f"{name}: --nodil-checkpoint: {err}") from None
        nodil = evaluate_detector(det, runs, gate=args.gate)
        t = nodil[0].total()
        print(f"NativeDB-RGB-model (trained and run with DIL-{det.dilation}): RMSE x {t.rmse_x:.3f} m, "
              f"y {t.rmse_y:.3f} m, heading {t.rmse_heading_deg:.2f} deg, speed {t.rmse_speed_kmh:.2f} km/h, "
              f"FN {t.fn}/{t.frames} ({100 * t.fn_rate:.2f} %), FP {t.fp}")
    curves = {}
    if args.operating_curve:
        try:
            for (v, d) in results:
                curves[f"{_VARIANT_DB[v]}-DIL-{d}"] = operating_curve(make(v, d), runs, args.operating_curve, args.gate)
            if nodil is not None:
                det = ComplexYOLODetector.from_checkpoint(args.nodil_checkpoint, variant="native", sensor=sensor,
                                                          detect=detect)
                curves["NativeDB-RGB-model"] = operating_curve(det, runs, args.operating_curve, args.gate)
        except ValueError as err:
            raise SystemExit(f"{name}: --operating-curve: {err}") from None
    main_key = ("native" if "native" in variants else variants[0], trained if trained in dilations else dilations[0])
    print()
    print(format_run_table(results[main_key], title=f"Table II (ours: {_VARIANT_DB[main_key[0]]}-DIL-{main_key[1]}, "
                                                      "per run; scenario = family)"))
    print()
    print(format_paper_table_ii())
    print()
    t3 = {}
    for (v, d), res in results.items():
        t3[f"{_VARIANT_DB[v]}-DIL-{d}"] = res
    if nodil is not None:
        t3["NativeDB-RGB-model"] = nodil[0]
    for (v, d), sq in seqs.items():
        ol = restrict(sq, "overlap", args.gate)
        if ol is not None:
            t3[f"{_VARIANT_DB[v]}-OL-DIL-{d}"] = ol
    if nodil is not None and (ol := restrict(nodil[1], "overlap", args.gate)) is not None:
        t3["NativeDB-OL-RGB-model"] = ol
    print(format_interval_table(t3, title="Table III (ours)"))
    print()
    print(format_paper_table_iii())
    print()
    t4 = {}
    if nodil is not None and (ol := restrict(nodil[1], "overlap", args.gate)) is not None:
        t4["RGB-own-model"] = ol
    for d in dilations:
        key = (main_key[0], d)
        ol = restrict(seqs[key], "overlap", args.gate)
        if ol is not None:
            t4[f"RGB-DIL-{d}" + ("-runtime" if d != trained else "")] = ol
    if t4:
        print(format_table_iv(t4, f"Table IV (ours: overlap runs, {_VARIANT_DB[main_key[0]]}; RGB-own-model: "
                                  f"trained without dilation; the others: the DIL-{trained} model, "
                                  "'-runtime' = dilation changed at run time only)"))
    else:
        print("Table IV (ours): no overlap runs in this data")
    print()
    print(format_paper_table_iv())
    if args.bootstrap:
        named = {f"{_VARIANT_DB[v]}-DIL-{d}": r for (v, d), r in results.items()}
        if nodil is not None:
            named["NativeDB-RGB-model"] = nodil[0]
        ref = f"{_VARIANT_DB[main_key[0]]}-DIL-{main_key[1]}"
        print()
        print(format_bootstrap(named, n=args.bootstrap, reference=ref if len(named) > 1 else None))
    if curves:
        print()
        print(format_operating_curve(curves, "Operating curve (ours): false negatives and boxes without a car "
                                             "against the score threshold"))
    if args.json:
        meta = {"data": str(args.data), "split": args.split, "runs": len(runs), "frames": n_frames,
                "sensor": info["sensor"], "fidelity": info["fidelity"], "trained_dilation": trained,
                "checkpoint": args.checkpoint, "pretrained": args.pretrained, "gate_m": args.gate,
                "detect": dataclasses.asdict(make("native", None).detect)}
        out = {f"{_VARIANT_DB[v]}-DIL-{d}": r for (v, d), r in results.items()}
        out.update({f"{k}-overlap": r for k, r in t4.items()})
        if nodil is not None:
            out["NativeDB-RGB-model"] = nodil[0]
        out.update({f"{k}-score-{t:g}": r for k, curve in curves.items() for t, r in curve.items()})
        write_json(args.json, out, meta=meta)
        print(f"wrote {args.json}")
    if args.frames_csv:
        named = {f"{_VARIANT_DB[v]}-DIL-{d}": r for (v, d), r in results.items()}
        if nodil is not None:
            named["NativeDB-RGB-model"] = nodil[0]
        columns = frame_tables_of_runs(named, runs, name="database")
        write_csv(args.frames_csv, columns)
        print(f"wrote {args.frames_csv} ({len(columns['frame'])} truth frames: one row per frame and database)")
    return 0


def _weights_path(value: str, flag: str):
    """A checkpoint path, or the path of the shipped weights of that name."""
    if os.path.exists(value):
        return value
    from perception.complexyolo.detector import PRETRAINED, pretrained_path

    if value not in PRETRAINED:
        raise FileNotFoundError(f"{flag}: {value} is neither a file nor shipped weights ({', '.join(sorted(PRETRAINED))})")
    return pretrained_path(value)


def cmd_refit_velocity(args: argparse.Namespace) -> int:
    from perception.complexyolo.checkpoint import CheckpointError
    from perception.complexyolo.train import refit_velocity
    from perception.datasets.h5 import DatasetError

    try:
        path = refit_velocity(_weights_path(args.weights, "--weights"), args.data, args.out, seed=args.seed,
                              speed_augment=not args.no_speed_augment)
    except (ValueError, FileNotFoundError, CheckpointError, DatasetError) as err:
        raise SystemExit(f"precrash refit-velocity: {err}") from None
    print(f"wrote {path}")
    return 0


def cmd_fit_refiner(args: argparse.Namespace) -> int:
    from perception.complexyolo.checkpoint import CheckpointError
    from perception.complexyolo.train import fit_refiner
    from perception.datasets.h5 import DatasetError

    _set_threads(args, "precrash fit-refiner")
    try:
        path = fit_refiner(_weights_path(args.weights, "--weights"), args.data, args.out, seed=args.seed,
                           epochs=args.epochs)
    except (ValueError, FileNotFoundError, CheckpointError, DatasetError) as err:
        raise SystemExit(f"precrash fit-refiner: {err}") from None
    print(f"wrote {path}")
    return 0


def cmd_export_detector(args: argparse.Namespace) -> int:
    from perception.complexyolo.checkpoint import CheckpointError, export_weights

    try:
        path, size = export_weights(args.checkpoint, args.out)
    except (FileNotFoundError, CheckpointError, ValueError) as err:
        raise SystemExit(f"precrash export-detector: {err}") from None
    print(f"wrote {path} ({size / 1e6:.2f} MB, no optimizer state)")
    return 0


def cmd_bench_detector(args: argparse.Namespace) -> int:
    from benchmarks.bench_detector import format_results, run

    print(format_results(run(repeats=args.repeats, paper=not args.no_paper, train_steps=args.train_steps, threads=args.threads)))
    return 0


def cmd_bench_backends(args: argparse.Namespace) -> int:
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        raise SystemExit("precrash bench backends: the ONNX rows need onnx and onnxruntime: "
                         "pip install -e .[onnx]") from None
    from benchmarks.bench_detector_backends import format_results, run

    sensors = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
    print(format_results(run(sensors, episodes=args.episodes, loop_episodes=args.loop_episodes, threads=args.threads)))
    return 0


def _refit_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """--weights, --data, --out, --seed of the commands that fit one part of existing weights."""
    parser.add_argument("--weights", required=True, help="checkpoint, exported weights or a shipped name (rdl, srr, ...)")
    parser.add_argument("--data", required=True, nargs="+",
                        help="HDF5 runs from `precrash record`, one file or several of one sensor set-up (their "
                             "train splits are used)")
    parser.add_argument("--out", required=True, help=f"weights written (atomically) with {what}")
    parser.add_argument("--seed", type=int, default=0)


def register(groups) -> None:
    t = groups.top.add_parser("train-detector", help="train ComplexYOLO on a recorded HDF5 dataset")
    t.add_argument("--data", required=True, nargs="+",
                   help="HDF5 runs from `precrash record`, e.g. data/rdl.h5 (several: their splits pooled)")
    t.add_argument("--preset", default="small", choices=["small", "paper"])
    t.add_argument("--dilation", type=int, default=3, help="radar-image dilation size (1 = none)")
    t.add_argument("--epochs", type=int, default=10)
    t.add_argument("--out", default="ckpt.pt", help="checkpoint written (atomically) after every epoch")
    t.add_argument("--resume", help="checkpoint to continue from")
    t.add_argument("--init", help="start a new run from these weights: a checkpoint, exported weights or a "
                                  "shipped name (rdl, srr, rdl-nodil, srr-nodil); fresh optimizer, epoch 1")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--batch-size", type=int, default=8)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--lr-schedule", default="constant", choices=["constant", "cosine"],
                   help="cosine: from --lr at epoch 1 down to 5 %% of it at the last epoch")
    t.add_argument("--refit-velocity", action="store_true",
                   help="with --resume: refit the velocity MLP on --data's ground truth (e.g. new data)")
    t.add_argument("--val-every", type=int, default=1, help="validate on the test runs every N epochs")
    t.add_argument("--val-frames", type=int, default=400, help="test frames per validation (0 = all)")
    t.add_argument("--train-frames", type=int, default=0, help="training frames drawn per epoch (0 = all)")
    t.add_argument("--threads", type=int, help="torch threads (default: torch's own; 1 is as fast on a busy 2-core CPU)")
    t.add_argument("--paste-p", type=float, default=0.0,
                   help="probability of pasting the car of another training frame into a frame (multi-car scenes "
                        "from one-car recordings; 0 = off)")
    t.add_argument("--sparse-body-p", type=float, default=0.0,
                   help="probability of thinning a training frame's body detections, so the network also learns cars "
                        "seen mostly by their wheels (perception.microdoppler.thin_body; 0 = off)")
    t.add_argument("--sparse-body-min-keep", type=float, default=0.1,
                   help="with --sparse-body-p: the body fraction kept is drawn uniformly from [this, 1]")
    t.add_argument("--no-speed-augment", action="store_true",
                   help="fit the velocity MLP on the recorded speeds only (velocity.SpeedAugmentation is on by default)")
    t.add_argument("--bf16", action="store_true",
                   help="bfloat16 autocast for the forward pass (about 1.6x the frames/s on CPUs with AMX or "
                        "AVX512-BF16; slower elsewhere)")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train_detector)

    e = groups.top.add_parser("eval-detector", help="the paper's Tables II, III and IV for a detector on recorded runs")
    e.add_argument("--data", required=True, help="HDF5 runs from `precrash record`, e.g. data/rdl_test.h5")
    e.add_argument("--checkpoint", help="checkpoint from train-detector (or exported weights)")
    e.add_argument("--pretrained", choices=["rdl", "srr"], help="the shipped weights instead of --checkpoint")
    e.add_argument("--variant", nargs="+", default=["native"], choices=list(_VARIANT_DB),
                   help="input database variant(s), applied at run time (model trained on native)")
    e.add_argument("--dilation", nargs="+", type=int,
                   help="radar-image dilation size(s) at run time (default: the trained one); 1 = RGB")
    e.add_argument("--nodil-checkpoint", help="a model trained without dilation: its rows join Tables III and IV")
    e.add_argument("--split", default="test", choices=["test", "train", "all"],
                   help="runs of the file to use (all: a separately recorded test file)")
    e.add_argument("--family", nargs="+", help="only runs of these scenario families (e.g. overlap)")
    e.add_argument("--max-runs", type=int, default=0, help="first N runs only (0 = all)")
    e.add_argument("--gate", type=float, default=2.5, help="matching gate, m")
    e.add_argument("--score-threshold", type=float, help="detection score threshold (default: the checkpoint's)")
    e.add_argument("--no-heading-fix", action="store_true",
                   help="keep the network's heading (no Doppler direction check of 180-degree flips)")
    e.add_argument("--bf16", action="store_true", help="network under bfloat16 autocast (DetectConfig.bf16)")
    e.add_argument("--no-ghost-filter", action="store_true",
                   help="keep boxes where a better box's double-bounce ghost falls (DetectConfig.suppress_ghosts)")
    e.add_argument("--no-speed-refinement", action="store_true",
                   help="report the velocity MLP's speed as it is (DetectConfig.refine_speed)")
    e.add_argument("--no-heading-refinement", action="store_true",
                   help="keep the network's heading (after the flip check) as it is (DetectConfig.refine_heading)")
    e.add_argument("--no-box-refinement", action="store_true",
                   help="keep the network's boxes (no second stage on the detections, DetectConfig.refine_box)")
    e.add_argument("--no-refiner-mirror", action="store_true",
                   help="the box refiner's corrections on the boxes' detections alone, not averaged with their "
                        "mirror image's (DetectConfig.refine_box_mirror)")
    e.add_argument("--mirror-tta", action="store_true",
                   help="merge the frame and its mirror image (DetectConfig.mirror_tta; twice the network cost)")
    e.add_argument("--rotation-tta", type=float, nargs="+", metavar="DEG",
                   help="also merge views rotated about the sensor by +-DEG each (DetectConfig.rotation_tta_deg; "
                        "two more network runs per angle, four with --mirror-tta)")
    near = e.add_mutually_exclusive_group()
    near.add_argument("--mirror-tta-near", type=float, nargs=2, metavar=("RANGE", "DEG"),
                      help="one view, plus the mirror view in frames with a box nearer than RANGE m and more than DEG "
                           "off the boresight (DetectConfig.mirror_tta_near, e.g. 6 45; default: off)")
    near.add_argument("--no-mirror-tta-near", action="store_true",
                      help="one view in every frame (DetectConfig.mirror_tta_near=None, the default: for weights "
                           "whose settings turn it on)")
    e.add_argument("--tta-view-threshold", type=float, metavar="SCORE",
                   help="with TTA, the score a view's box needs to join the merge (DetectConfig.tta_view_threshold; "
                        "default: the score threshold, which the merged score must reach)")
    e.add_argument("--json", help="also write the metrics as JSON (perception.evaluation format)")
    e.add_argument("--frames-csv", metavar="PATH",
                   help="also write every ground-truth frame of every database evaluated as a CSV row: matched or "
                        "not, the errors, and the car's detections and wheel detections in the recorded frame "
                        "(`perception.evaluation.frame_tables_of_runs`), for failure analysis")
    e.add_argument("--operating-curve", type=float, nargs="+", metavar="SCORE",
                   help="also print FN per interval and the boxes without a car at each of these score thresholds, "
                        "for every database (`perception.complexyolo.evaluate.operating_curve`; one more detector "
                        "pass each; one view only)")
    e.add_argument("--bootstrap", type=int, metavar="N",
                   help="also print 95 %% intervals of every metric from N resamples of the runs, and the paired "
                        "differences of the other databases against the native one (`perception.evaluation."
                        "bootstrap`; e.g. 2000)")
    e.add_argument("--threads", type=int, help="torch threads")
    e.set_defaults(func=cmd_eval_detector)

    x = groups.top.add_parser("export-detector", help="strip a training checkpoint to shippable weights")
    x.add_argument("--checkpoint", required=True)
    x.add_argument("--out", required=True, help="e.g. perception/weights/rdl.pt")
    x.set_defaults(func=cmd_export_detector)

    r = groups.top.add_parser("refit-velocity", help="refit only the velocity MLP of detector weights on recorded runs")
    _refit_arguments(r, "the new velocity MLP")
    r.add_argument("--no-speed-augment", action="store_true",
                   help="fit on the recorded speeds only (without it the MLP is also taught other speeds by "
                        "scaling each box's Doppler, up to where the sensor aliases the wheel tops)")
    r.set_defaults(func=cmd_refit_velocity)

    f = groups.top.add_parser("fit-refiner", help="fit the box refiner (second stage on the detections) of "
                              "detector weights on recorded runs")
    _refit_arguments(f, "the refiner")
    f.add_argument("--epochs", type=int, default=40)
    f.add_argument("--threads", type=int, help="torch threads")
    f.set_defaults(func=cmd_fit_refiner)

    b = groups.bench.add_parser("detector", help="ComplexYOLO inference ms per 416x416 frame and training frames/s")
    b.add_argument("--repeats", type=int, default=20)
    b.add_argument("--train-steps", type=int, default=5, help="timed training steps (batch 8)")
    b.add_argument("--threads", type=int, default=1, help="torch threads (1: robust on a shared CPU)")
    b.add_argument("--no-paper", action="store_true", help="skip the (slow) paper preset")
    b.set_defaults(func=cmd_bench_detector)
    b = groups.bench.add_parser("backends", help="ComplexYOLO on torch (shipped, dense), ONNX Runtime fp32 and int8 "
                                                 "side by side on env frames; env steps/s with it live")
    b.add_argument("--sensors", default="srr,rdl", help="comma-separated sensors")
    b.add_argument("--episodes", type=int, default=3, help="Overlap episodes whose frames are measured")
    b.add_argument("--loop-episodes", type=int, default=5, help="episodes of each env steps/s row")
    b.add_argument("--threads", type=int, default=1, help="torch, BLAS and ONNX Runtime threads")
    b.set_defaults(func=cmd_bench_backends)
