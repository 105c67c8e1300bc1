"""Policies on the command line: `evaluate`, `policies`, `bank`, `tune-rule`, `train-policy`, `train-stopping`.

Every user error (a bad value, a bank that does not match, a missing or foreign file) ends the
command with one line on stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import precrash_env

SENSORS = ("srr", "rdl")
FIDELITIES = ("detection", "signal")  # perception.sensors.FIDELITIES, detection first (the default)


def _user_errors(name: str, fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except (ValueError, FileNotFoundError, TypeError) as err:
            raise SystemExit(f"precrash {name}: {err}") from None

    return run


def _json_arg(text: str | None, name: str) -> dict[str, Any]:
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{name} must be a JSON object, got {text!r} ({err})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be a JSON object, got {text!r}")
    return value


def _check_env(env_id: str) -> None:
    if env_id not in precrash_env.ENV_CLASS_NAMES:
        raise ValueError(f"unknown env {env_id!r}; known: {list(precrash_env.ENV_CLASS_NAMES)}")


def env_config(args: argparse.Namespace, bank: str | None = None) -> dict[str, Any]:
    """The env config of the common options (--config, --scenario, --perception, --sensor, --fidelity)."""
    config = _json_arg(getattr(args, "config", None), "--config")
    own = {"perception", "sensor", "fidelity", "bank"} & set(config)
    if own:
        raise ValueError(f"--config must not set {sorted(own)}: use their own options")
    scenario = _json_arg(getattr(args, "scenario", None), "--scenario")
    if scenario:
        config["scenario"] = scenario
    config.update(perception=args.perception, sensor=args.sensor, fidelity=args.fidelity)
    if bank is not None:
        config["bank"] = bank
    return config


def _common(p: argparse.ArgumentParser, env_default: str = "PreCrash-Mixed-v0") -> None:
    from precrash_env.perceivers import perceiver_names

    p.add_argument("--env", default=env_default, help=f"one of {list(precrash_env.ENV_CLASS_NAMES)}")
    p.add_argument("--perception", default="oracle", choices=perceiver_names())
    p.add_argument("--sensor", default="srr", choices=SENSORS)
    p.add_argument("--fidelity", default="detection", choices=FIDELITIES)
    p.add_argument("--config", help="JSON object of more env config, e.g. '{\"reward\": {\"false_irreversible_cost\": 10}}'")
    p.add_argument("--no-progress", action="store_true")


# --- evaluate ---------------------------------------------------------------------------------

def cmd_evaluate(args: argparse.Namespace) -> int:
    from policies import load_policy
    from policies.evaluate import (format_summary, results_payload, run_episodes, summarise, with_policy_config,
                                   write_json_atomic)

    _check_env(args.env)
    policy = load_policy(args.policy)
    config = with_policy_config(env_config(args, args.bank), policy)
    records = run_episodes(args.env, policy, args.episodes, args.seed, config, progress=not args.no_progress)
    print(format_summary(f"{args.env}  policy={args.policy}  perception={args.perception}  sensor={args.sensor}"
                         + (f"  bank={args.bank}" if args.bank else ""), summarise(records)))
    if args.out:
        write_json_atomic(args.out, results_payload(args.env, args.policy, config, args.seed, records))
        print(f"wrote {args.out}")
    return 0


def cmd_policies(args: argparse.Namespace) -> int:
    from policies.registry import ALIASES, policy_doc, policy_names

    width = max(map(len, policy_names()))
    for name in policy_names():
        print(f"{name:{width}s}  {policy_doc(name)}")
    print("\naliases: " + ", ".join(f"{a} -> {n}" for a, n in sorted(ALIASES.items())))
    print("a path loads too: a rule .json (tune-rule), a stopping policy .json (train-stopping), a run directory (train-policy) or an SB3 .zip")
    return 0


# --- bank ---------------------------------------------------------------------------------------

def cmd_bank(args: argparse.Namespace) -> int:
    from precrash_env.bank import build_bank, load_bank

    _check_env(args.env)
    t0 = time.perf_counter()
    path = build_bank(args.env, env_config(args), args.seed, args.episodes, args.out, workers=args.workers,
                      progress=not args.no_progress)
    dt = time.perf_counter() - t0
    bank = load_bank(path)
    steps = sum(e.steps for e in bank.episodes.values())
    print(f"banked {len(bank.episodes)} episodes of {args.env} ({bank.perception} on {args.sensor}, "
          f"{args.fidelity} fidelity, {bank.describe_seeds()}, {steps} steps) in {dt:.1f} s "
          f"({1000 * dt / len(bank.episodes):.0f} ms per episode on {args.workers} workers); wrote {path} "
          f"({os.path.getsize(path) / 1e6:.1f} MB)")
    return 0


# --- tune-rule ------------------------------------------------------------------------------------

def cmd_tune_rule(args: argparse.Namespace) -> int:
    from perception.atomic import write_text_atomic
    from policies.rl import parse_seed_range
    from policies.tune import DEFAULT_GRID, tune_rule
    from precrash_env.bank import build_bank, load_bank

    _check_env(args.env)
    lo, hi = parse_seed_range(args.train_seeds, "--train-seeds")
    grid = _json_arg(args.grid, "--grid") or DEFAULT_GRID
    with tempfile.TemporaryDirectory(prefix="precrash-tune-") as tmp:
        bank = args.bank
        if bank is None:
            bank = os.path.join(tmp, "train-bank.h5")
            build_bank(args.env, env_config(args), lo, hi - lo, bank, workers=args.workers,
                       progress=not args.no_progress)
        held = set(load_bank(bank).seeds)
        missing = sorted(set(range(lo, hi)) - held)
        if missing:
            raise ValueError(f"--train-seeds {args.train_seeds}: {len(missing)} seeds are not in the bank {bank} "
                             f"(first {missing[0]})")
        config = env_config(args, bank)
        result = tune_rule(args.env, config, range(lo, hi), grid, progress=not args.no_progress)
        fingerprint = load_bank(bank).fingerprint
    print(result.table())
    print(f"\nbest: {result.best!r}: mean reward {result.best_reward:.4f} on seeds {lo}..{hi - 1} "
          f"(the default rule: {result.default_reward:.4f})")
    payload = result.best.to_json(
        tuned_on={"env": args.env, "perception": args.perception, "sensor": args.sensor, "fidelity": args.fidelity,
                  "config": _json_arg(args.config, "--config"), "train_seeds": [lo, hi],
                  "bank_fingerprint": fingerprint},
        objective="mean episode reward", best_mean_reward=result.best_reward,
        default_mean_reward=result.default_reward, grid={k: list(v) for k, v in grid.items()},
        command=args.command_line)
    write_text_atomic(args.out, lambda fh: json.dump(payload, fh, indent=1))
    print(f"wrote {args.out}")
    return 0


# --- train-policy ----------------------------------------------------------------------------------

def cmd_train_policy(args: argparse.Namespace) -> int:
    from policies.rl import TrainSpec, parse_seed_range, train

    _check_env(args.env)
    extra = _json_arg(args.config, "--config")
    overrides = _json_arg(args.hyperparams, "--hyperparams")
    if args.warm_start:
        from policies import load_policy

        load_policy(args.warm_start)  # the teacher exists, before any work
        training = dict(overrides.get("training", {}))
        training["warm_start"] = {**training.get("warm_start", {}), "teacher": args.warm_start,
                                  "steps": args.warm_start_steps}
        overrides["training"] = training
    spec = TrainSpec(
        env_id=args.env, perception=args.perception, sensor=args.sensor, fidelity=args.fidelity,
        bank=args.bank, val_bank=args.val_bank, algo=args.algo, timesteps=args.timesteps, seed=args.seed,
        n_envs=args.n_envs, train_seeds=parse_seed_range(args.train_seeds, "--train-seeds"),
        val_seeds=parse_seed_range(args.val_seeds, "--val-seeds"), eval_freq=args.eval_freq, env_config=extra,
        overrides=overrides)
    t0 = time.perf_counter()
    out = train(spec, args.out, resume=args.resume, progress=not args.no_progress,
                command=args.command_line)
    meta = json.loads((Path(out) / "metadata.json").read_text())
    best = meta["best"]
    print(f"trained {args.algo} for {args.timesteps} timesteps in {time.perf_counter() - t0:.0f} s; best validation "
          f"mean reward {best['mean_reward']:.4f} at {best['timesteps']} timesteps; `--policy {out}` evaluates it")
    return 0


# --- train-stopping --------------------------------------------------------------------------------

def cmd_train_stopping(args: argparse.Namespace) -> int:
    from policies import load_policy
    from policies.seeds import HELD_OUT_SEED
    from policies.rules import TTCThresholdPolicy
    from policies.stopping import describe, fit_stopping, stopping_data
    from precrash_env.bank import load_bank

    _check_env(args.env)
    banks = {"--bank": load_bank(args.bank), "--val-bank": load_bank(args.val_bank)}
    if args.false_fire_bank:
        banks["--false-fire-bank"] = load_bank(args.false_fire_bank)
        if banks["--false-fire-bank"].env_id == banks["--bank"].env_id and (
                set(banks["--false-fire-bank"].seeds) & set(banks["--bank"].seeds)):
            raise ValueError("--false-fire-bank shares seeds with --bank: constraint episodes must not be trained on")
    for flag, bank in banks.items():
        if max(bank.seeds) >= HELD_OUT_SEED:
            raise ValueError(f"{flag} {bank.path} holds seeds from {HELD_OUT_SEED} on, which are kept for held-out "
                             f"comparisons; train and validate on seeds below it")
    shared = set(banks["--bank"].seeds) & set(banks["--val-bank"].seeds)
    if shared:
        raise ValueError(f"--bank and --val-bank share {len(shared)} seeds (first {min(shared)}): validation "
                         f"episodes must not be trained on")
    rule = load_policy(args.reversible)
    if not isinstance(rule, TTCThresholdPolicy):
        raise ValueError(f"--reversible must name a TTC rule (a name or a rule .json), got {type(rule).__name__}")
    trees = _json_arg(args.trees, "--trees")
    t0 = time.perf_counter()
    train = stopping_data(args.env, env_config(args, args.bank), rule.params, args.arm_ttc, not args.no_progress)
    val = stopping_data(args.env, env_config(args, args.val_bank), rule.params, args.arm_ttc, not args.no_progress)
    constraint = None
    if args.false_fire_bank:
        ff = banks["--false-fire-bank"]
        constraint = stopping_data(ff.env_id, env_config(args, args.false_fire_bank), rule.params, args.arm_ttc,
                                   not args.no_progress)
    meta = {"trained_on": {"env": args.env, "perception": args.perception, "sensor": args.sensor,
                           "fidelity": args.fidelity, "config": _json_arg(args.config, "--config"),
                           "train_seeds": [min(banks["--bank"].seeds), max(banks["--bank"].seeds) + 1],
                           "val_seeds": [min(banks["--val-bank"].seeds), max(banks["--val-bank"].seeds) + 1],
                           "episodes": {"train": len(banks["--bank"].seeds), "val": len(banks["--val-bank"].seeds)},
                           "bank_fingerprint": banks["--bank"].fingerprint,
                           "reversible_from": str(args.reversible),
                           **({"false_fire_bank": {"env": banks["--false-fire-bank"].env_id,
                                                   "seeds": [min(banks["--false-fire-bank"].seeds),
                                                             max(banks["--false-fire-bank"].seeds) + 1]}}
                              if args.false_fire_bank else {})},
            "armed_steps": {"train": int(len(train.x)), "val": int(len(val.x))},
            "command": args.command_line}
    fit = fit_stopping(train, val, rule.params, args.arm_ttc, args.iterations, trees, args.seed, metadata=meta,
                       constraint=constraint, max_false_fires=args.max_false_fires)
    print(describe(fit.history))
    best = fit.history[fit.best_iteration - 1]
    fit.policy.save(args.out)
    margin = f", fire margin {fit.policy.fire_margin:.3f}" if constraint is not None else ""
    print(f"kept iteration {fit.best_iteration}{margin}: validation mean reward {best['val_mean_reward']:.4f} "
          f"({time.perf_counter() - t0:.0f} s); wrote {args.out}; `--policy {args.out}` evaluates it")
    return 0


# --- study ------------------------------------------------------------------------------------------

def _names(text: str, flag: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError(f"{flag} must name at least one, comma-separated, got {text!r}")
    return names


def cmd_study(args: argparse.Namespace) -> int:
    from policies.study import StudyGrid, run_study

    grid = StudyGrid(envs=_names(args.envs, "--envs"), perceptions=_names(args.perception, "--perception"),
                     policies=_names(args.policies, "--policies"), sensors=_names(args.sensor, "--sensor"),
                     fidelity=args.fidelity, episodes=args.episodes, seed=args.seed,
                     config=_json_arg(args.config, "--config"), env_configs=_json_arg(args.env_config, "--env-config"),
                     chunk=args.chunk, reference=args.reference)
    result = run_study(grid, args.out, workers=args.workers, backend=args.backend, ray_address=args.ray_address,
                       progress=not args.no_progress, bootstrap=args.bootstrap)
    c = result.computed
    print(f"{len(grid.cells())} cells x {grid.episodes} episodes; computed {c['perception']} perception and "
          f"{c['evaluation']} policy chunks (the rest were stored); wrote {args.out}/summary.md, summary.csv, "
          f"episodes.csv and plots/")
    return 0


# --- compare ----------------------------------------------------------------------------------------

def cmd_compare(args: argparse.Namespace) -> int:
    from perception.atomic import write_text_atomic
    from policies import load_policy
    from policies.compare import compare, format_markdown
    from policies.evaluate import run_episodes, with_policy_config
    from policies.offline import rollout
    from precrash_env.bank import load_bank

    _check_env(args.env)
    names = [n for n in args.policies.split(",") if n]
    if len(set(names)) != len(names) or len(names) < 1:
        raise ValueError(f"--policies must name distinct policies, got {args.policies!r}")
    reference = args.reference or names[0]
    if reference not in names:
        raise ValueError(f"--reference {reference!r} is not one of --policies {names}")
    policies = {n: load_policy(n) for n in names}  # every name checked before any work
    if args.bank:
        bank = load_bank(args.bank)
        lo, hi = (bank.seeds[0], bank.seeds[-1] + 1) if args.seeds is None else _seed_range(args.seeds)
        seeds = [s for s in bank.seeds if lo <= s < hi]
        config = env_config(args, args.bank)
        records = {n: rollout(p, args.env, with_policy_config(config, p), seeds, progress=not args.no_progress)
                   for n, p in policies.items()}
    else:
        if args.seeds is None:
            raise ValueError("give --seeds A:B (and optionally --bank)")
        lo, hi = _seed_range(args.seeds)
        config = env_config(args)
        records = {n: run_episodes(args.env, p, seeds=range(lo, hi), config=with_policy_config(config, p),
                                   progress=not args.no_progress) for n, p in policies.items()}
    result = compare(records, reference, n=args.bootstrap, seed=0)
    title = (f"{args.env}, perception {args.perception}, sensor {args.sensor}, seeds {lo}..{hi - 1}"
             + (f", bank {os.path.basename(args.bank)}" if args.bank else ""))
    text = format_markdown(result, title)
    print(text)
    if args.markdown:
        write_text_atomic(args.markdown, lambda fh: fh.write(text))
    if args.out:
        write_text_atomic(args.out, lambda fh: json.dump({"command": args.command_line, "title": title,
                                                          **result.to_json()}, fh, indent=1))
    return 0


def _seed_range(text: str) -> tuple[int, int]:
    from policies.rl import parse_seed_range

    return parse_seed_range(text, "--seeds")


def cmd_export_policy(args: argparse.Namespace) -> int:
    from policies.learned import export_run

    out = export_run(args.run, args.out)
    size = sum(p.stat().st_size for p in out.iterdir())
    print(f"exported {args.run} to {out} ({size / 1e3:.0f} kB): `--policy {out}` loads it")
    return 0


def cmd_bench_policies(args: argparse.Namespace) -> int:
    from benchmarks.bench_policies import format_rows, run

    print(format_rows(run(args.steps, args.repeats, args.bank_episodes)))
    return 0


def register(groups: Any) -> None:
    from policies.rl import ALGO_NAMES
    from policies.seeds import TRAIN_SEEDS, VAL_SEEDS
    from policies.stopping import DEFAULT_TREES

    top = groups.top
    e = top.add_parser("evaluate", help="run a policy over seeded episodes and print the timing summary")
    _common(e, "PreCrash-Overlap-v0")
    e.add_argument("--policy", default="ttc", help="a name of `precrash policies`, a rule or stopping .json, a run directory "
                                                     "or an SB3 .zip")
    e.add_argument("--bank", help="replay the perception from this bank (`precrash bank`)")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i")
    e.add_argument("--scenario", help="JSON dict of scenario parameters, e.g. '{\"approach\": \"front\"}'")
    e.add_argument("--out", help="write per-episode results and the summary as JSON")
    e.set_defaults(func=_user_errors("evaluate", cmd_evaluate))

    c = top.add_parser("compare", help="paired comparison of policies on the same episodes, bootstrap intervals")
    _common(c)
    c.add_argument("--policies", required=True, help="comma-separated names or paths, e.g. ttc,hindsight,rule.json")
    c.add_argument("--reference", help="the policy the others are differenced against (default: the first)")
    c.add_argument("--bank", help="score on this bank's episodes (fast, offline); without it episodes run live")
    c.add_argument("--seeds", help="A:B, the seeds A .. B-1 (default with --bank: all of the bank's)")
    c.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples")
    c.add_argument("--out", help="write the comparison as JSON")
    c.add_argument("--markdown", help="write the tables as markdown")
    c.set_defaults(func=_user_errors("compare", cmd_compare))

    from policies.seeds import HELD_OUT_SEED

    sd = top.add_parser("study", help="time-to-trigger across envs x perceivers x sensors x policies, paired, "
                                      "with bootstrap intervals, resumable (docs/study.md)")
    sd.add_argument("--envs", required=True, help="comma-separated env ids")
    sd.add_argument("--perception", required=True, help="comma-separated perceivers (`precrash policies` lists them)")
    sd.add_argument("--policies", required=True, help="comma-separated policy names or paths")
    sd.add_argument("--sensor", default="srr", help="comma-separated sensors (srr, rdl)")
    sd.add_argument("--fidelity", default="detection", choices=FIDELITIES)
    sd.add_argument("--episodes", type=int, default=200, help="episodes per cell (the same seeds in every cell)")
    sd.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="first seed (default: the held-out range)")
    sd.add_argument("--config", help="JSON object of more env config for every cell")
    sd.add_argument("--env-config", help="JSON object env id -> more env config for that env's cells, over --config "
                                         "(e.g. a front-only scenario for one family)")
    sd.add_argument("--reference", help="the perceiver differences are taken against (default: oracle if in the grid)")
    sd.add_argument("--chunk", type=int, default=25, help="episodes per task (and per stored result)")
    sd.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples")
    sd.add_argument("--out", required=True, help="study folder (resumed if it holds the same grid)")
    sd.add_argument("--workers", type=int, default=1, help="processes (local) or Ray CPUs (local Ray)")
    sd.add_argument("--backend", default="local", choices=["local", "ray"])
    sd.add_argument("--ray-address", help="a Ray cluster to join (default: $RAY_ADDRESS, else a local Ray)")
    sd.add_argument("--no-progress", action="store_true")
    sd.set_defaults(func=_user_errors("study", cmd_study))

    x = top.add_parser("export-policy", help="copy a training run's policy for inference (no optimizer state)")
    x.add_argument("--run", required=True, help="run directory of `precrash train-policy`")
    x.add_argument("--out", required=True, help="directory to write (e.g. policies/shipped/rl-mixed-oracle)")
    x.set_defaults(func=_user_errors("export-policy", cmd_export_policy))

    bp = groups.bench.add_parser("policies", help="training env steps/s live and from a bank, bank build ms/episode")
    bp.add_argument("--steps", type=int, default=2000)
    bp.add_argument("--repeats", type=int, default=3)
    bp.add_argument("--bank-episodes", type=int, default=20)
    bp.set_defaults(func=cmd_bench_policies)

    p = top.add_parser("policies", help="list the registered policy names")
    p.set_defaults(func=cmd_policies)

    b = top.add_parser("bank", help="run a perceiver once over seeded episodes and store its estimates (HDF5)")
    _common(b)
    b.add_argument("--seed", type=int, default=0, help="first episode seed")
    b.add_argument("--episodes", type=int, required=True)
    b.add_argument("--out", required=True, help="bank file to write (atomically)")
    b.add_argument("--workers", type=int, default=2, help="worker processes (the bytes do not depend on it)")
    b.set_defaults(func=_user_errors("bank", cmd_bank))

    t = top.add_parser("tune-rule", help="grid-search the TTC rule for mean reward on training seeds")
    _common(t)
    t.add_argument("--bank", help="a bank holding the training seeds (default: built for the run, then removed)")
    t.add_argument("--train-seeds", default="0:2000", help="A:B, the seeds A .. B-1 (default 0:2000)")
    t.add_argument("--grid", help="JSON {param: [values]} over reversible_ttc_s, irreversible_ttc_s, confirm_frames")
    t.add_argument("--workers", type=int, default=2, help="worker processes of the bank build")
    t.add_argument("--out", required=True, help="rule JSON to write; `--policy FILE` loads it")
    t.set_defaults(func=_user_errors("tune-rule", cmd_tune_rule))

    r = top.add_parser("train-policy", help="train an activation policy with stable-baselines3 / sb3-contrib")
    _common(r)
    r.add_argument("--bank", help="training episodes from this bank (radar perception at oracle speed)")
    r.add_argument("--val-bank", help="validation bank (default: built in --out from --val-seeds)")
    r.add_argument("--algo", default="maskable-ppo", choices=ALGO_NAMES)
    r.add_argument("--timesteps", type=int, default=200_000)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--n-envs", type=int, default=2, help="parallel envs (SubprocVecEnv for more than one)")
    r.add_argument("--train-seeds", default=f"{TRAIN_SEEDS[0]}:{TRAIN_SEEDS[1]}", help="A:B, when no --bank")
    r.add_argument("--val-seeds", default=f"{VAL_SEEDS[0]}:{VAL_SEEDS[1]}", help="A:B, when no --val-bank")
    r.add_argument("--eval-freq", type=int, default=50_000, help="timesteps between validations (and checkpoints)")
    r.add_argument("--hyperparams", help="JSON {section: {key: value}} over policies/hyperparams.yml")
    r.add_argument("--warm-start", help="a policy (name or path) to clone before RL: actor on its actions, critic "
                                        "on its returns (actor-critic algorithms)")
    r.add_argument("--warm-start-steps", type=int, default=200_000, help="env steps of the teacher to clone")
    r.add_argument("--out", required=True, help="run directory")
    r.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    r.set_defaults(func=_user_errors("train-policy", cmd_train_policy))

    st = top.add_parser("train-stopping", help="fit the fire timing by policy iteration for optimal stopping "
                                                "on banks (boosted trees; seconds to minutes)")
    _common(st)
    st.add_argument("--bank", required=True, help="training bank (`precrash bank`)")
    st.add_argument("--val-bank", required=True, help="validation bank (picks the iteration), seeds apart from --bank")
    st.add_argument("--reversible", default="ttc", help="the TTC rule (name or .json) whose reversible stage is kept")
    st.add_argument("--arm-ttc", type=float, default=0.5, help="steps with an estimated TTC below this (s) may fire")
    st.add_argument("--iterations", type=int, default=5, help="policy iterations")
    st.add_argument("--false-fire-bank", help="validation bank of another family (e.g. PreCrash-Passing-v0, same "
                                              "perception) on which at most --max-false-fires fires may be false")
    st.add_argument("--max-false-fires", type=int, default=0, help="false fires allowed on --false-fire-bank")
    st.add_argument("--trees", help=f"JSON over the boosting parameters (keys of {sorted(DEFAULT_TREES)})")
    st.add_argument("--seed", type=int, default=0, help="seed of the trees' subsampling")
    st.add_argument("--out", required=True, help="policy .json to write; `--policy FILE` loads it")
    st.set_defaults(func=_user_errors("train-stopping", cmd_train_stopping))
