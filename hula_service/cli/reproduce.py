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

EXIT_FAILED_RUNS = 1

DESCRIPTION = """\
Rerun the paper's experiments: HULA over seeds and the penalty baseline over the authors' sweep
of call penalties, in the trap, shortcut and partially observable worlds. Writes results.json,
report.md, timings.json and figures/ to --out; finished runs are kept in --out/runs and skipped
when the command is run again (an interrupted run loses nothing that had finished).
"""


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
        "--quick",
        action="store_true",
        help="2 seeds and 600-episode DQN runs: a few minutes (the tabular runs are the same); "
        "2 seeds are too few for intervals, so it reports means only",
    )
    p.add_argument(
        "--seeds", type=positive_int, metavar="N", help="seeds per agent (default 5, quick 2)"
    )
    p.add_argument(
        "--jobs", type=positive_int, metavar="K", help="runs at once (default: the CPUs here)"
    )
    p.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local process pool, or a Ray cluster (pip install 'hula[ray]')",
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


def cmd_reproduce(args: argparse.Namespace) -> int:
    from hula_service.reproduce.core import reproduce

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


def _num(x: float | None, fmt: str = ".3f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _ci(stat: dict[str, Any], fmt: str = ".2f") -> str:
    """``mean [low, high]``, or the mean alone where there is no interval."""
    mean = _num(stat.get("mean"), fmt)
    if stat.get("low") is None or stat.get("high") is None:
        return mean
    return f"{mean} [{format(stat['low'], fmt)}, {format(stat['high'], fmt)}]"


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
