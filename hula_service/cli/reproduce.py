"""``hula reproduce``: rerun every experiment of the paper and report against its numbers.

:func:`add_parser` registers the subcommand on the ``hula`` command's subparsers; :func:`main`
runs it alone (``python -m hula_service.reproduce``). User errors raise ``ValueError``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any

from hula_service.cli.argtypes import OneLineParser, positive_int, run
from hula_service.evaluate.curves import interval_text

EXIT_FAILED_RUNS = 1

DESCRIPTION = """\
Rerun the paper's experiments: HULA over seeds and the penalty baseline over the authors' sweep
of call penalties, in the trap, shortcut and partially observable worlds. Writes results.json,
report.md, timings.json and figures/ to --out; finished runs are kept in --out/runs and skipped
when the command is run again (an interrupted run loses nothing that had finished).

--suite minigrid instead trains DQN HULA over seeds and the DQN penalty baseline on MiniGrid
(LavaGap by default; pip install 'hula-service[minigrid]') and compares HULA with random asking
and the Q-gap heuristic at matched calls: writes minigrid.json, minigrid.md and a figure to --out
(and a MiniGrid section in --out/report.md when a paper run is there); its training runs and
evaluations are kept in --out/minigrid and skipped when the command is run again.

--suite continuous trains HULA for continuous actions over seeds and the penalty baseline over a
sweep of call costs on Pendulum-v1 and InvertedPendulum-v5 with actuator noise (MuJoCo's: pip
install mujoco), and compares HULA with random asking and the twin critics' disagreement at 1 and
2 mean calls per episode: writes continuous.json, continuous.md and a figure per env to --out;
its runs are kept in --out/continuous.
"""

PAPER_ONLY = {
    "worlds": "--worlds",
    "dqn_episodes": "--dqn-episodes",
    "backend": "--backend",
    "ray_address": "--ray-address",
}
"""Options of the paper suite (``dest``: flag), refused under the other suites."""
MINIGRID_ONLY = {"envs": "--envs", "eval_episodes": "--eval-episodes"}
"""Options of the minigrid (and continuous) suite, refused under ``--suite paper``."""
CONTINUOUS_ONLY = {"steps": "--steps"}
"""Options of the continuous suite only."""


def _worlds(text: str) -> tuple[str, ...]:
    return tuple(w.strip() for w in text.split(",") if w.strip())


def default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def add_parser(subparsers: Any) -> None:
    """Register ``reproduce`` (with its own ``func``) on an ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "reproduce",
        help="rerun the paper's experiments and compare with its numbers",
        description=DESCRIPTION,
    )
    configure(p)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="folder for results and runs")
    p.add_argument(
        "--suite",
        choices=["paper", "minigrid", "continuous"],
        default="paper",
        help="paper: the paper's experiments (default); minigrid: HULA against random asking "
        "and the Q-gap on MiniGrid, and the penalty baseline; continuous: the same for "
        "continuous actions, against the twin critics' disagreement",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="2 seeds and 600-episode DQN runs: a few minutes (the tabular runs are the same); "
        "2 seeds are too few for intervals, so it reports means only (minigrid suite: 2 seeds, "
        "600 training and 60 evaluation episodes; continuous: 1 seed, 600-step runs, 4 "
        "evaluation episodes)",
    )
    p.add_argument(
        "--seeds",
        type=positive_int,
        metavar="N",
        help="seeds per agent (default 5, quick 2; minigrid 3, quick 2; continuous 3, quick 1)",
    )
    p.add_argument(
        "--jobs", type=positive_int, metavar="K", help="runs at once (default: the CPUs here)"
    )
    p.add_argument(
        "--backend",
        choices=["local", "ray"],
        default=None,
        help="local process pool (default), or a Ray cluster (pip install 'hula-service[ray]'); "
        "paper suite only",
    )
    p.add_argument(
        "--ray-address",
        metavar="ADDR",
        help="Ray cluster to join (default: RAY_ADDRESS, else start one here)",
    )
    p.add_argument(
        "--worlds",
        type=_worlds,
        metavar="W[,W...]",
        default=None,
        help="only these worlds (trap, shortcut, partial; default all)",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        metavar="E",
        help="training episodes of every run (default: the trainers' own; a smoke test)",
    )
    p.add_argument(
        "--dqn-episodes",
        type=positive_int,
        metavar="E",
        help="training episodes of each DQN run (partial world), overriding --episodes/--quick",
    )
    p.add_argument(
        "--envs",
        metavar="ID[,ID...]",
        default=None,
        help="minigrid suite: the environments (default MiniGrid-LavaGapS7-v0; also "
        "MiniGrid-LavaCrossingS9N1-v0); continuous suite: Gymnasium ids with Box actions "
        "(default Pendulum-v1,InvertedPendulum-v5)",
    )
    p.add_argument(
        "--steps",
        type=positive_int,
        metavar="N",
        help="continuous suite: env steps of each training (default: the learner's 50,000)",
    )
    p.add_argument(
        "--eval-episodes",
        type=positive_int,
        metavar="E",
        help="minigrid suite: evaluation episodes per policy and rule (default 500, quick 60; "
        "continuous 200, quick 4)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)


def settings_from_args(args: argparse.Namespace) -> Any:
    from hula_service.reproduce import plan

    seeds = (
        args.seeds
        if args.seeds is not None
        else (plan.QUICK_SEEDS if args.quick else plan.FULL_SEEDS)
    )
    dqn_episodes = args.dqn_episodes if args.dqn_episodes is not None else args.episodes
    if dqn_episodes is None and args.quick:
        dqn_episodes = plan.QUICK_DQN_EPISODES
    return plan.ReproductionSettings(
        quick=bool(args.quick),
        seeds=seeds,
        worlds=args.worlds or plan.WORLDS,
        tabular_episodes=args.episodes,
        dqn_episodes=dqn_episodes,
    )


def _refuse(args: argparse.Namespace, options: dict[str, str], suite: str) -> None:
    for dest, flag in options.items():
        value = getattr(args, dest, None)
        if value is not None and not (dest == "backend" and value == "local"):
            raise ValueError(f"{flag} does not apply to --suite {suite}")


def cmd_reproduce(args: argparse.Namespace) -> int:
    suite = getattr(args, "suite", "paper")
    if suite == "continuous":
        _refuse(args, {**PAPER_ONLY, "episodes": "--episodes"}, "continuous")
        return cmd_continuous(args)
    _refuse(args, CONTINUOUS_ONLY, suite)
    if suite == "minigrid":
        _refuse(args, PAPER_ONLY, "minigrid")
        return cmd_minigrid(args)
    _refuse(args, MINIGRID_ONLY, "paper")
    from hula_service.reproduce.core import reproduce

    args.backend = args.backend or "local"
    if args.ray_address is not None and args.backend != "ray":
        raise ValueError("--ray-address applies to --backend ray only")
    settings = settings_from_args(args)
    jobs = (
        args.jobs if args.jobs is not None else (None if args.backend == "ray" else default_jobs())
    )
    result = reproduce(
        settings,
        args.out,
        backend=args.backend,
        jobs=jobs,
        ray_address=args.ray_address,
        progress=not args.quiet,
        figures=not args.no_figures,
    )
    runs = result.runs
    if runs.failed:
        print(
            f"reproduce: {len(runs.failed)} of {len(runs.failed) + len(runs.records)} runs failed "
            f"(see above); the {len(runs.records)} finished ones are kept in {result.out / 'runs'}"
            " - run the same command again to retry the rest",
            file=sys.stderr,
        )
        return EXIT_FAILED_RUNS
    results = result.results or {}
    print(
        f"reproduce: {len(runs.computed)} runs computed, {len(runs.cached)} reused, "
        f"{result.wall_s:.0f} s -> {result.out}"
    )
    from hula_service.reproduce.aggregate import MIN_SEEDS

    worlds = results.get("worlds", {})
    for world, s in worlds.items():
        t = s["table1"]
        print(
            f"  {world:<9} top-5 {_ci(t['top5'])} (paper {t['top5']['paper']}), "
            f"top-10 {_ci(t['top10'])} (paper {t['top10']['paper']}), "
            f"Spearman {_ci(t['spearman'], '.3f')}"
        )
    if worlds and settings.seeds < MIN_SEEDS:
        print(
            f"  {settings.seeds} seed{'s are' if settings.seeds != 1 else ' is'} too few for an "
            "interval: means only, and no claim about the paper's values from them"
        )
    elif worlds:
        print("  [95% interval: Wilson over the pooled cells for top-N, t over seeds for Spearman]")
    print(f"  report: {result.out / 'report.md'}")
    return 0


def cmd_minigrid(args: argparse.Namespace) -> int:
    from hula_service.reproduce import minigrid_suite as ms

    suite = ms.MiniGridSuite.make(
        quick=bool(args.quick),
        envs=ms.parse_envs(args.envs) if args.envs is not None else None,
        seeds=args.seeds,
        train_episodes=args.episodes,
        eval_episodes=args.eval_episodes,
    )
    jobs = args.jobs if args.jobs is not None else default_jobs()
    done = ms.run_suite(
        suite, args.out, jobs=jobs, progress=not args.quiet, figures=not args.no_figures
    )
    trained = done.trained
    if trained.failed or done.result is None:
        total = len(trained.failed) + len(trained.records)
        print(
            f"reproduce: {len(trained.failed)} of {total} runs failed (see above); the "
            f"{len(trained.records)} finished ones are kept in {ms.runs_root(done.out)} - run the "
            "same command again to retry the rest",
            file=sys.stderr,
        )
        return EXIT_FAILED_RUNS
    print(
        f"reproduce minigrid: {len(trained.computed)} runs trained, {len(trained.cached)} reused, "
        f"{done.wall_s:.0f} s -> {done.out}"
    )
    for env_id, r in done.result["envs"].items():
        for row in r["matched"]:
            cells = [
                f"{k} {_ci(row[k]['mean_return'], '.3f')} ({row[k]['mean_calls']['mean']:.2f})"
                for k in ms.RULES
            ]
            cells.append(f"hula - qgap {_ci(row['hula_minus_qgap']['mean_return'], '+.4f')}")
            print(f"  {env_id} at {row['target_calls']:g} calls: " + "; ".join(cells))
    if suite.quick:
        print("  quick mode: too few seeds and episodes to support the comparison")
    print(f"  report: {done.out / 'minigrid.md'}")
    return 0


def cmd_continuous(args: argparse.Namespace) -> int:
    from hula_service.reproduce import continuous_suite as cs

    suite = cs.ContinuousSuite.make(
        quick=bool(args.quick),
        envs=cs.parse_envs(args.envs) if args.envs is not None else None,
        seeds=args.seeds,
        steps=args.steps,
        eval_episodes=args.eval_episodes,
    )
    jobs = args.jobs if args.jobs is not None else default_jobs()
    done = cs.run_suite(
        suite, args.out, jobs=jobs, progress=not args.quiet, figures=not args.no_figures
    )
    if done.result is None:
        summary = done.trained
        total = len(summary.failed) + len(summary.records)
        print(
            f"reproduce: {len(summary.failed)} of {total} {done.what} failed (see above); the "
            f"finished ones are kept in {done.out / 'continuous'} - run the same command again "
            "to retry the rest",
            file=sys.stderr,
        )
        return EXIT_FAILED_RUNS
    print(
        f"reproduce continuous: {len(done.trained.computed)} runs trained, "
        f"{len(done.trained.cached)} reused, {done.wall_s:.0f} s -> {done.out}"
    )
    for env_id, r in done.result["envs"].items():
        print(f"  {env_id}: robot alone {_ci(r['never']['mean_return'])}")
        for row in r["matched"]:
            cells = [f"{k} {_ci(row[k]['mean_return'])}" for k in cs.RULES]
            cells.append(f"hula - random {_ci(row['hula_minus_random'], '+.2f')}")
            print(f"    at {row['target_calls']:g} calls: " + "; ".join(cells))
    if suite.quick:
        print("  quick mode: too few steps, seeds and episodes to support the comparison")
    print(f"  report: {done.out / 'continuous.md'}")
    return 0


def _num(x: float | None, fmt: str = ".3f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _ci(stat: dict[str, Any], fmt: str = ".2f") -> str:
    """``mean [low, high]``, or the mean alone where there is no interval."""
    return interval_text(stat, fmt, missing="n/a")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="hula reproduce", description=DESCRIPTION)
    configure(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    return run(
        build_parser().parse_args(argv),
        prog="hula reproduce",
        interrupted="interrupted (finished runs are kept)",
    )
