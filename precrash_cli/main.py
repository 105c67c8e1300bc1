"""`precrash` entry point: demo, record, report, bench, plus every `cmd_*` module (evaluate: cmd_policies).

A command family lives in its own `precrash_cli/cmd_<family>.py` with
`register(groups: Subcommands)`; it is discovered here, so families never edit
this file to add a command.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import pkgutil
import shlex
import signal
import sys
import threading
import time
import weakref
from dataclasses import dataclass

import precrash_env  # noqa: F401  (registers the ids; light: the envs load on first use)


# (env id, sensor, perception, share of --episodes): ground truth on both set-ups, then the radar trackers
# in the loop on the series radar (each frame simulated, clustered and tracked: ~10x the oracle's cost)
DEMO_ROWS = (
    *((env, sensor, "oracle", 1.0) for env in ("PreCrash-Overlap-v0", "PreCrash-Passing-v0") for sensor in ("srr", "rdl")),
    *((env, "srr", perception, 0.1) for perception in ("standard", "imm-eot")
      for env in ("PreCrash-Overlap-v0", "PreCrash-Passing-v0")),
    # the single-frame detector (its shipped weights, ~25 ms a frame) on both set-ups, and on the research
    # radar its variants: no dilation, wheel Doppler replaced (chassis), wheels removed (wheelext)
    *((env, sensor, "complexyolo", 0.03) for sensor in ("rdl", "srr")
      for env in ("PreCrash-Overlap-v0", "PreCrash-Passing-v0")),
    *(("PreCrash-Overlap-v0", "rdl", f"complexyolo-{v}", 0.017) for v in ("nodil", "chassis", "wheelext")),
)
# relative cost of one episode (the detector's rows first, so that two workers finish together)
_EPISODE_COST = {"oracle": 1.0, "standard": 25.0, "imm-eot": 35.0}  # measured: 0.02, 0.5, 0.7 s
_DETECTOR_EPISODE_COST = 180.0  # 2.5-4.8 s


def _demo_row(job: tuple[str, str, str, int, int]) -> tuple[str, str, str, object, dict]:
    from threadpoolctl import threadpool_limits

    env_id, sensor, perception, episodes, seed = job
    if perception.startswith("complexyolo"):
        import torch

        torch.set_num_threads(1)  # rows run in parallel processes: one thread each
    from policies.evaluate import results_payload, run_episodes, summarise
    from policies.registry import load_policy

    config = {"perception": perception, "sensor": sensor}
    with threadpool_limits(1):  # (BLAS too: the detector's sparse layers are BLAS products)
        records = run_episodes(env_id, load_policy("ttc"), episodes, seed, config, progress=False)
    return env_id, sensor, perception, summarise(records), results_payload(env_id, "ttc", config, seed, records)


def cmd_demo(args: argparse.Namespace) -> int:
    """TTC rule on Overlap and Passing: oracle perception on both sensor set-ups, then the radar trackers."""
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    from policies.evaluate import write_json_atomic

    t0 = time.perf_counter()
    jobs = [(env, sensor, perception, max(1, round(share * args.episodes)), args.seed)
            for env, sensor, perception, share in DEMO_ROWS]
    print(f"precrash demo: TTC rule policy, seeded episodes (seed {args.seed}), "
          f"{args.workers} worker processes\n")
    if args.workers > 1:
        cost = [j[3] * _EPISODE_COST.get(j[2], _DETECTOR_EPISODE_COST) for j in jobs]
        order = sorted(range(len(jobs)), key=lambda i: -cost[i])
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            done = list(tqdm(pool.map(_demo_row, [jobs[i] for i in order]), total=len(jobs), desc="demo rows",
                             disable=args.no_progress))
        results = [None] * len(jobs)
        for i, r in zip(order, done):
            results[i] = r
    else:
        results = [_demo_row(j) for j in tqdm(jobs, desc="demo rows", disable=args.no_progress)]
    print(format_table([(env, sensor, perception, s) for env, sensor, perception, s, _ in results]))
    print("\nrdl is one front radar (+-60 deg): rear and wide-angle approaches are outside its view.\n"
          "standard / imm-eot track the simulated SRR point clouds (detection fidelity); a tracker needs a few\n"
          "frames to confirm a track; complexyolo detects the car in every single frame (shipped small-preset\n"
          "weights; its variants change the radar input at run time). Every perceiver's estimates reach the\n"
          "policy one radar cycle after their frame (config perception_latency_cycles), the oracle's included.")
    if args.out:
        payload = {f"{env}/{sensor}/{perception}": p for env, sensor, perception, _, p in results}
        write_json_atomic(args.out, {"format": "precrash-demo/2", "runs": payload})
        print(f"wrote {args.out}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def format_table(rows) -> str:
    def ms(v):
        return "-" if v is None else f"{v:.0f}"

    def pct(v):
        return "-" if v != v else f"{100 * v:.1f}"

    head = (f"{'env':22s} {'sensor':6s} {'perception':20s} {'episodes':>8s} {'collisions':>10s} {'trigger %':>9s} {'in-window %':>11s} "
            f"{'lead ms p5/med/p95':>19s} {'misses':>6s} {'false fires':>11s}")
    lines = [head, "-" * len(head)]
    for env_id, sensor, perception, s in rows:
        lead = f"{ms(s.lead_time_ms_p5)}/{ms(s.lead_time_ms_median)}/{ms(s.lead_time_ms_p95)}"
        lines.append(f"{env_id:22s} {sensor:6s} {perception:20s} {s.episodes:8d} {s.collisions:10d} {pct(s.trigger_rate):>9s} "
                     f"{pct(s.in_window_rate):>11s} {lead:>19s} {s.misses:6d} {s.false_fires:11d}")
    return "\n".join(lines)


def cmd_bench_radar(args: argparse.Namespace) -> int:
    from benchmarks.bench_radar import format_results, run

    print(format_results(run(args.repeats)))
    return 0


def cmd_bench_soak(args: argparse.Namespace) -> int:
    from benchmarks.bench_soak import format_rows, run

    print(format_rows(run(args.oracle, args.radar)))
    return 0


def cmd_bench_study(args: argparse.Namespace) -> int:
    from benchmarks.bench_study import format_rows, run

    print(format_rows(run(args.episodes, args.repeats, args.study_episodes)))
    return 0


def cmd_bench_env(args: argparse.Namespace) -> int:
    from benchmarks.bench_env import format_rows, run

    print(format_rows(run(args.steps, args.repeats)))
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    """Record radar runs of a catalogue into an HDF5 dataset and print a one-paragraph summary."""
    from precrash_env.recording import dataset_summary, default_sensor, record

    try:
        sensor = args.sensor or default_sensor(args.catalog)
        t0 = time.perf_counter()
        path = record(args.catalog, sensor, args.fidelity, args.runs, args.out, seed=args.seed,
                      workers=args.workers, progress=not args.no_progress)
    except ValueError as err:
        raise SystemExit(f"precrash record: {err}") from None
    elapsed = time.perf_counter() - t0
    s = dataset_summary(path)
    families = ", ".join(f"{k} {v}" for k, v in s["families"].items())
    print(f"recorded {s['runs']} runs of {args.catalog} (sensor {s['sensor']}, {s['fidelity']} fidelity, "
          f"seed {args.seed}) in {elapsed:.1f} s ({s['runs'] / elapsed:.2f} runs/s on {args.workers} workers): "
          f"{s['frames']} frames, {s['detections_per_frame']:.1f} detections per frame on average, target truth "
          f"valid on {s['frames_with_truth']} frames; families: {families}; split {s['train']} train / "
          f"{s['test']} test runs; wrote {s['path']}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from perception.radar.report import format_report, sensor_statistics
    from perception.sensors import get_sensor

    sensors = ["rdl", "srr"] if args.sensor == "both" else [args.sensor]
    for name in sensors:
        sensor = get_sensor(name)
        stats, md_range = sensor_statistics(sensor, args.fidelity, args.seed, args.passes)
        print(format_report(sensor, stats, md_range, args.fidelity))
        print()
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="precrash", description="Radar pre-crash safety toolkit")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="TTC rule on Overlap and Passing: oracle on both sensors, then the radar trackers")
    d.add_argument("--episodes", type=int, default=300,
                   help="per oracle row (trackers run 10 %%, the detector 3 %%, its variants 1.7 %%)")
    d.add_argument("--workers", type=int, default=2, help="worker processes (rows run in parallel)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="results/demo.json", help="JSON of every episode ('' to skip)")
    d.add_argument("--no-progress", action="store_true")
    d.set_defaults(func=cmd_demo)

    report = sub.add_parser("report", help="reports beside the paper's figures (see `precrash report -h`)")
    reports = report.add_subparsers(dest="report", required=True)
    r = reports.add_parser("sensor", help="detection statistics per distance interval vs the paper")
    r.add_argument("--sensor", default="both", choices=["rdl", "srr", "both"])
    r.add_argument("--fidelity", default="detection", choices=["detection", "signal"])
    r.add_argument("--passes", type=int, default=3)
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=cmd_report)

    bench = sub.add_parser("bench", help="speed benchmarks (see `precrash bench -h`)")
    benches = bench.add_subparsers(dest="bench", required=True)
    b = benches.add_parser("env", help="env steps/s vs highway-fast-v0")
    b.add_argument("--steps", type=int, default=2000)
    b.add_argument("--repeats", type=int, default=5)
    b.set_defaults(func=cmd_bench_env)
    b = benches.add_parser("soak", help="many episodes in one process: RSS and open fds along the way")
    b.add_argument("--oracle", type=int, default=10_000, help="oracle episodes")
    b.add_argument("--radar", type=int, default=500, help="radar-perception (imm-eot) episodes")
    b.set_defaults(func=cmd_bench_soak)
    b = benches.add_parser("study", help="study cell episodes/s through the bank vs live; 1 vs 2 workers")
    b.add_argument("--episodes", type=int, default=20, help="episodes of a cell")
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--study-episodes", type=int, default=40, help="episodes per cell of the small study")
    b.set_defaults(func=cmd_bench_study)
    b = benches.add_parser("radar", help="signal and detection fidelity frame times vs the FFT floor")
    b.add_argument("--repeats", type=int, default=11)
    b.set_defaults(func=cmd_bench_radar)

    r = sub.add_parser("record", help="record radar runs of a scenario catalogue into an HDF5 dataset")
    r.add_argument("--catalog", required=True,
                   help="paper-rdl, paper-srr, a family (overlap, passing, crossing, sudden, evasive, mixed) or "
                        "random-poses / random-poses-near / random-poses-edge (one car per frame at random poses before a "
                        "standing sensor: 4-19 m, 2-7 m, or at the edge of the view)")
    r.add_argument("--sensor", choices=["rdl", "srr"], help="sensor set-up (default: the catalogue's own)")
    r.add_argument("--runs", type=int, required=True)
    r.add_argument("--fidelity", default="detection", choices=["signal", "detection"])
    r.add_argument("--out", required=True, help="HDF5 file to write (atomically), e.g. data/rdl.h5")
    r.add_argument("--seed", type=int, default=0, help="run i uses seed + i; also seeds the 70/30 split")
    r.add_argument("--workers", type=int, default=2, help="worker processes")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=cmd_record)

    groups = Subcommands(top=sub, report=reports, bench=benches)
    for module in command_modules():
        module.register(groups)
    return p


@dataclass(frozen=True)
class Subcommands:
    """Where a `precrash_cli.cmd_*` module adds its parsers (each sets `func`)."""

    top: argparse._SubParsersAction
    report: argparse._SubParsersAction
    bench: argparse._SubParsersAction


def command_modules() -> list:
    """Every `precrash_cli/cmd_*.py`, imported, in name order: one file per command family."""
    import precrash_cli

    names = sorted(m.name for m in pkgutil.iter_modules(precrash_cli.__path__) if m.name.startswith("cmd_"))
    return [importlib.import_module(f"precrash_cli.{name}") for name in names]


def _package_dir(name: str) -> str:
    """The folder of an installed package, found without importing it (numba takes a second to import)."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(f"{name} is not installed")
    return os.path.join(list(spec.submodule_search_locations)[0], "")


_UNSAFE_DIRS = tuple(_package_dir(name) for name in ("numba", "llvmlite"))


def _unsafe_to_raise(frame) -> bool:
    """True while `frame` runs where an exception raised by a signal handler is lost or corrupts the call:
    in a finalizer (`__del__`, a weakref callback), or in numba's or llvmlite's Python code (callbacks of the
    compiler, the boxing of a kernel's results)."""
    while frame is not None:
        code = frame.f_code
        if code.co_name == "__del__" or code.co_filename == weakref.__file__ or code.co_filename.startswith(
                _UNSAFE_DIRS):
            return True
        frame = frame.f_back
    return False


class _Termination:
    """SIGTERM (a job killed by its scheduler) and SIGINT (Ctrl-C) unwind the command (SystemExit(128 + 15),
    KeyboardInterrupt), so the atomic writers remove their temporary files instead of leaving them behind.

    Inside `perception.jit.compiled_calls()` the signal is raised again when the block ends; where raising is
    otherwise unsafe (`_unsafe_to_raise`) the handler arranges a new delivery after `retry_s`, until one lands
    in ordinary code; a delivery that finds the exit already unwinding (being handled: the clean-up runs) or
    the command finished does nothing. Installed by `main` for the command's duration."""

    retry_s = 0.05
    signals = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.done = self.requested = False

    def handle(self, signum: int, frame) -> None:
        if self.done or isinstance(sys.exc_info()[1], (SystemExit, KeyboardInterrupt)):
            return
        jit = sys.modules.get("perception.jit")  # not imported: no kernel can be running
        if jit is not None and jit.in_compiled_calls():  # raised again as the block ends
            jit.defer_signal(signum)
            return
        if _unsafe_to_raise(frame):
            timer = threading.Timer(self.retry_s, self._again, (signum,))
            timer.daemon = True
            timer.start()
            return
        self.requested = True
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)

    def _again(self, signum: int) -> None:
        if not self.done:
            signal.raise_signal(signum)


_DIRECTORY_OUTPUTS = ("train-policy", "export-policy", "study")  # their --out is a directory


def _check_outputs(args: argparse.Namespace, argv: list[str]) -> None:
    """Every output file option (--out, --json, --markdown) is a place a file can be written, checked before
    the command's work starts (not when its results are ready)."""
    from perception.atomic import check_writable

    if _command_name(argv) in _DIRECTORY_OUTPUTS:
        return
    for key in ("out", "json", "markdown"):
        value = getattr(args, key, None)
        if isinstance(value, str) and value:
            check_writable(value, f"--{key}")


def _command_name(argv: list[str]) -> str:
    """The (sub)command words of `argv`, e.g. "report wheels"."""
    words = []
    for a in argv[:2]:
        if a.startswith("-"):
            break
        words.append(a)
    return " ".join(words)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.command_line = "precrash " + " ".join(shlex.quote(a) for a in argv)  # what made the results, for metadata
    termination = _Termination()
    if "perception.jit" in sys.modules:  # (main called again in one process, as the tests do)
        sys.modules["perception.jit"].reset_compiled_calls()
    previous = {s: signal.signal(s, termination.handle) for s in termination.signals}
    try:
        _check_outputs(args, argv)
        return args.func(args)
    except (ValueError, OSError) as err:  # a user's error (bad value, file, place): one line, not a traceback
        if os.environ.get("PRECRASH_TRACEBACK"):
            raise
        raise SystemExit(f"precrash {_command_name(argv)}: {err}") from None
    finally:
        termination.done = True
        if not termination.requested:  # (else a late retry must not meet the default action: keep ours)
            for s, handler in previous.items():
                signal.signal(s, handler)


if __name__ == "__main__":
    sys.exit(main())
