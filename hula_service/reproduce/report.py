"""``report.md``: Table 1, the figures and a comparison with the paper and the authors' numbers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hula_service.evaluate.curves import interval_text
from hula_service.reproduce.aggregate import AT_CALLS, MIN_SEEDS, RULE_LABELS, too_few_seeds
from hula_service.reproduce.runner import atomic_write

SECTION_BEGIN = "<!-- minigrid -->"
SECTION_END = "<!-- /minigrid -->"
"""Markers of the section ``hula reproduce --suite minigrid`` adds at the end of a report."""


def added_section(text: str) -> str:
    """The block between the markers (the markers included), or ``""``; a begin marker
    without its end counts up to the end of the text (the section is always last)."""
    begin = text.find(SECTION_BEGIN)
    if begin == -1:
        return ""
    end = text.find(SECTION_END, begin)
    stop = len(text) if end == -1 else end + len(SECTION_END)
    return text[begin:stop].rstrip("\n") + "\n"


def with_added_section(path: Path, text: str) -> str:
    """``text`` (a new report for ``path``) with the section of the report there, if any: a
    rerun of the paper's suite keeps the MiniGrid suite's section."""
    kept = added_section(path.read_text(encoding="utf-8")) if path.is_file() else ""
    return text + "\n" + kept if kept else text


WORLD_TITLES = {
    "trap": "trap world",
    "shortcut": "shortcut world",
    "partial": "partially observable",
}


def _f(x: Any, fmt: str = ".2f") -> str:
    return "–" if x is None else format(x, fmt)


def _stat(s: dict[str, Any] | None, fmt: str = ".2f") -> str:
    """``mean ± half-width`` of a 95% t-interval (just the mean with too few seeds for one)."""
    return interval_text(s, fmt, half_width=True)


def _ci(s: dict[str, Any] | None, fmt: str = ".2f") -> str:
    """``mean [low, high]``: for intervals that need not be symmetric (Wilson, clipped)."""
    return interval_text(s, fmt)


def too_few_note(seeds: int) -> str:
    """What a report with fewer than ``MIN_SEEDS`` seeds says instead of intervals."""
    return (
        f"**{seeds} seed{'s are' if seeds != 1 else ' is'} too few for an interval**: every "
        "number below is a mean over seeds without one, and this report makes no claim from "
        "them about agreeing or disagreeing with the paper or between rules (intervals need at "
        f"least {MIN_SEEDS} seeds: run without --quick, or with --seeds {MIN_SEEDS} or more)."
    )


def _table1(worlds: dict[str, Any]) -> list[str]:
    names = list(worlds)
    head = "| | " + " | ".join(WORLD_TITLES.get(w, w) for w in names) + " |"
    lines = [head, "|---" * (len(names) + 1) + "|"]
    rows = [
        ("top-5, ours", "top5"),
        ("top-5, paper", "top5:paper"),
        ("top-10, ours", "top10"),
        ("top-10, paper", "top10:paper"),
        ("top-5, tie-aware", "top5_tie_aware"),
        ("top-10, tie-aware", "top10_tie_aware"),
        ("Spearman, ours", "spearman"),
        ("top-5, Q-gap heuristic", "qgap_top5"),
        ("top-10, Q-gap heuristic", "qgap_top10"),
        ("Spearman, Q-gap heuristic", "qgap_spearman"),
    ]
    for label, key in rows:
        if key.endswith("_tie_aware") and not any(key in worlds[w]["table1"] for w in names):
            continue  # results of an older run
        cells = []
        for w in names:
            t = worlds[w]["table1"]
            if key.endswith(":paper"):
                cells.append(_f(t[key.split(":")[0]].get("paper"), ".1f"))
            else:
                cells.append(_ci(t.get(key)))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    per_seed = []
    for w in names:
        t = worlds[w]["table1"]
        vals = ", ".join(
            f"{a:.1f}/{b:.1f}"
            for a, b in zip(t["top5"]["values"], t["top10"]["values"], strict=True)
        )
        per_seed.append(f"{WORLD_TITLES.get(w, w)}: {vals}")
    lines.append("")
    lines.append("Per seed (top-5/top-10): " + "; ".join(per_seed) + ".")
    tie_aware = [
        f"{WORLD_TITLES.get(w, w)}: "
        + ", ".join(f"{x:.1f}" for x in worlds[w]["table1"]["top5_tie_aware"]["values"])
        for w in names
        if "top5_tie_aware" in worlds[w]["table1"]
    ]
    if tie_aware:
        lines.append(
            "Per seed, tie-aware top-5 (a learned top-5 cell counts when its true variance is at "
            "least the true 5th largest): " + "; ".join(tie_aware) + "."
        )
    return lines


def _verdict(ours: dict[str, Any], paper: float | None) -> str:
    if ours.get("mean") is None:
        return "no value"
    m = ours["mean"]
    if paper is None:
        return f"{_ci(ours)} (no paper value)"
    if ours.get("low") is None:
        n = ours.get("n") or 0
        return (
            f"{m:.2f} (the paper: {paper:.1f}; {n} seed{'s' if n != 1 else ''} "
            "too few for an interval, so no comparison)"
        )
    low, high = ours["low"], ours["high"]
    if low <= paper <= high:
        return f"{_ci(ours)}, the paper's {paper:.1f} is inside our interval"
    side = "below" if paper < low else "above"
    return f"{_ci(ours)}, the paper's {paper:.1f} is {side} our interval"


def _table1_text(worlds: dict[str, Any]) -> list[str]:
    out = []
    for w, s in worlds.items():
        t = s["table1"]
        ties = sum(1 for x in t["top5"]["ties_at_cut"] + t["top10"]["ties_at_cut"] if x > 1)
        tie_note = (
            f" The true variance is tied at the top-N cut in {ties} of the "
            f"{2 * len(t['seeds'])} seed-N cases (cells sharing a window share a value), "
            "so some overlap there depends on tie-breaking (row-major)."
            if ties
            else ""
        )
        out.append(
            f"- **{WORLD_TITLES.get(w, w)}**: top-5 {_verdict(t['top5'], t['top5'].get('paper'))};"
            f" top-10 {_verdict(t['top10'], t['top10'].get('paper'))}; Spearman "
            f"{_ci(t['spearman'])} (Q-gap heuristic: {_ci(t['qgap_spearman'])}).{tie_note}"
        )
    return out


def _at_calls(world: str, s: dict[str, Any]) -> list[str]:
    cols = [f"{x:g}" for x in AT_CALLS]
    lines = [
        f"**{WORLD_TITLES.get(world, world)}** (return at the given mean calls per episode, "
        "interpolated along each seed's curve; – where a seed's curve does not reach it):",
        "",
        "| rule | " + " | ".join(f"{c} calls" for c in cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    for rule in ("hula", "penalty", "oracle", "qgap", "random_states", "random_p"):
        row = s["at_calls"].get(rule, {})
        lines.append(
            f"| {RULE_LABELS[rule]} | " + " | ".join(_stat(row.get(c), ".1f") for c in cols) + " |"
        )
    wins = {"qgap": 0, "random_states": 0, "random_p": 0, "penalty": 0}
    compared = dict.fromkeys(wins, 0)
    gap_to_oracle = []
    for c in cols:
        h = s["at_calls"]["hula"].get(c)
        if h is None:
            continue
        for rule in wins:
            other = s["at_calls"].get(rule, {}).get(c)
            if other is not None:
                compared[rule] += 1
                wins[rule] += int(h["mean"] > other["mean"])
        o = s["at_calls"]["oracle"].get(c)
        if o is not None:
            gap_to_oracle.append(o["mean"] - h["mean"])
    parts = [
        f"HULA's mean is above {RULE_LABELS[r]} at {wins[r]} of {compared[r]} budgets"
        for r in wins
        if compared[r]
    ]
    lines.append("")
    if any(too_few_seeds(s["at_calls"]["hula"].get(c)) for c in cols):
        lines.append("Means over too few seeds for an interval: shown, not compared.")
        return lines
    if parts:
        lines.append("; ".join(parts) + ".")
    if gap_to_oracle:
        lines.append(
            f"Oracle (top-N by the exact variance) minus HULA: {min(gap_to_oracle):+.1f} to "
            f"{max(gap_to_oracle):+.1f} return at these budgets"
            + (
                "; where it is negative HULA is ahead: the highest-variance states are not "
                "always where a call is worth most."
                if min(gap_to_oracle) < 0
                else "."
            )
        )
    return lines


def _value_or_range(point: dict[str, Any], key: str) -> str:
    """An authors' point's ``key`` (``calls`` or ``return``): ``lo..hi`` where it is a range."""
    if f"{key}_range" in point:
        lo, hi = point[f"{key}_range"]
        return f"{lo:g}..{hi:g}"
    return f"{point[key]:g}"


def _comparison(world: str, s: dict[str, Any]) -> list[str]:
    comp = s["comparison"]
    lines = [f"**{WORLD_TITLES.get(world, world)}**", ""]
    rows = comp["hula"]
    if rows:
        lines += [
            "| authors' HULA point (calls, return) | our HULA return at those calls | difference |",
            "|---|---|---|",
        ]
        for r in rows:
            x, y = _value_or_range(r, "calls"), _value_or_range(r, "return")
            lines.append(
                f"| ({x}, {y}) | {_f(r['ours_return'], '.1f')} | {_f(r['difference'], '+.1f')} |"
            )
        diffs = [r["difference"] for r in rows if r["difference"] is not None]
        if diffs:
            lines += [
                "",
                f"Mean difference over the {len(diffs)} comparable points: "
                f"{sum(diffs) / len(diffs):+.1f}.",
            ]
        lines.append("")
    rows = comp["penalty"]
    if rows:
        lines += ["| authors' penalty agent | ours (calls, return) |", "|---|---|"]
        for r in rows:
            c = f"c={r['penalty']:g}: " if "penalty" in r else ""
            x, y = _value_or_range(r, "calls"), _value_or_range(r, "return")
            if "ours_calls" in r:
                ours = f"({_f(r['ours_calls'], '.1f')}, {_f(r['ours_return'], '.1f')})"
            elif "ours_return_at_calls" in r:
                ours = f"return {_f(r['ours_return_at_calls'], '.1f')} at {x} calls"
            else:
                ours = "– (penalty not swept)"
            lines.append(f"| {c}({x}, {y}) | {ours} |")
        lines.append("")
    tc = s["training_expert_calls"]
    paper = tc.get("paper_per_penalty_agent")
    pen_curve = s["curves"]["penalty"]
    eps = pen_curve[0]["training_episodes"]["mean"] if pen_curve else None
    calls = tc["penalty"]["mean"]
    line = (
        f"Expert calls in training: HULA {max(tc['hula']) if tc['hula'] else 0} (none, by "
        f"construction); each penalty agent {_stat(tc['penalty'], '.0f')} over "
        f"{_f(eps, '.0f')} training episodes"
    )
    if paper and calls is not None and eps:
        line += (
            f": {calls / eps:.2f} calls per training episode, against the paper's about "
            f"{paper:,} per agent ({paper / 5e6:.3f} per episode if spread over the authors' 5 M "
            "episodes; the paper does not say how it counted). Either way HULA needs none."
        )
    else:
        line += "."
    lines.append(line)
    mc = s["monte_carlo_check"]
    if mc["points"]:
        lines.append(
            f"Monte Carlo check ({mc['episodes_per_point']} episodes a point, as the authors): "
            f"the exact return lies in the 95% interval at {100 * mc['return_covered']:.0f}% of "
            f"{mc['points']} points, the exact calls at {100 * mc['calls_covered']:.0f}%."
        )
    return lines


DIFFERENCES = """\
- **Slip semantics.** The paper's text says the agent "moves in the desired direction with
  probability 0.45"; the authors' code (and ours) replaces the chosen action with probability
  0.45 by one drawn uniformly from all four, so the intended move happens with probability
  0.6625. Our worlds are therefore the authors' worlds, less slippery than the text suggests.
- **The corrected second-moment update.** The paper prints
  `M <- r^2 + 2 gamma Q(s', a') + gamma^2 M(s', a')` without the factor `r` in the cross term;
  the authors' code has it, and so do we. The authors then bootstrap from `max_b M(s', b)`; we use
  `M(s', a')` at `a' = argmax Q`, the second moment of the policy that is deployed. Our learned
  variance is thus an estimate of a well-defined quantity, which the exact solve checks.
- **Discounted ground truth, computed exactly.** The authors compared HULA's variance (learned
  with gamma 0.9) with Monte Carlo variances of *undiscounted* returns. We compare like with like:
  the exact variance of the discounted return (gamma 0.9) of the same greedy policy, from two
  linear solves. In the partially observable world every true cell has zero variance, so the
  ground truth pools returns-to-go over the cells sharing a window, weighted by visits.
- **Exact deployment numbers.** Each curve point is an exact expectation (dynamic programming
  over steps left, state and budget) instead of a 1000-episode average, and our curves are not
  smoothed (the authors' plots use a rolling mean of window 4). Monte Carlo points are kept as a
  check of the exact solver.
- **Training length and learners.** Our tabular agents train for {tabular} episodes with a
  visit-count step size, not 5-10 M episodes with step size 0.1 (Table 1 shows whether that is
  enough). DQN trains for {dqn} episodes with lambda-returns ({dqn_detail}) and the trainer's
  current defaults (each run's full config is in results.json), not the authors' one-step
  targets, 100-step episodes and 10 k (HULA) / 30 k (penalty) episodes with checkpoint selection.
- **Same budgets for every rule.** HULA and the heuristics share the HULA policy's moves and
  call in a top-N set of states; only the ranking differs (learned variance, Q-gap, exact
  variance, or random). The partial world is evaluated over 25 steps for every rule; the
  penalty agents' numbers over the authors' 30 steps are in results.json (`authors_horizon`).
"""


def _differences(runs: list[dict[str, Any]]) -> str:
    def episodes(learner: str) -> str:
        found = sorted(
            {r["spec"]["config"]["episodes"] for r in runs if r["spec"]["learner"] == learner}
        )
        return " / ".join(f"{e:,}" for e in found) if found else "(no runs)"

    dqn = [r["spec"]["config"] for r in runs if r["spec"]["learner"] == "dqn"]
    detail = (
        f"lambda {dqn[0]['lam']:g}, at most {dqn[0]['max_episode_steps']} steps an episode"
        if dqn
        else "no DQN runs"
    )
    return DIFFERENCES.format(tabular=episodes("tabular"), dqn=episodes("dqn"), dqn_detail=detail)


def write_report(out: Path, results: dict[str, Any], *, figures: bool = True) -> Path:
    worlds = results["worlds"]
    settings = results["settings"]
    n_runs = len(results["runs"])
    few = settings["seeds"] < MIN_SEEDS
    lines = [
        "# HULA: reproduction of the paper's experiments",
        "",
        f"Package version {results['package_version']}; {settings['seeds']} seeds per "
        f"agent; {n_runs} training runs; worlds: {', '.join(worlds)}"
        + ("; **quick mode** (short DQN training)" if settings["quick"] else "")
        + ". Every number below is in `results.json`, with each run's settings.",
        "",
        *([too_few_note(settings["seeds"]), ""] if few else []),
        "## Table 1: do the learned and the true high-variance states agree?",
        "",
        "Share of the N highest-variance states (free cells) that the learned map and the ground "
        "truth both put in their top N: the mean over seeds and, in brackets, the 95% Wilson "
        "score interval of the share over the cells pooled across seeds (k of N cells agree in "
        "each seed; it stays within [0, 1] and treats the cells as independent). Spearman: the "
        "mean and the 95% t-interval over seeds, clipped to [-1, 1]."
        + (" No intervals: too few seeds." if few else ""),
        "",
        *_table1(worlds),
        "",
        *_table1_text(worlds),
        "",
    ]
    if figures:
        lines += ["## Variance maps", ""]
        for w in worlds:
            lines += [f"![learned vs true variance, {w}](figures/variance_{w}.png)", ""]
        lines += [
            "## Expert calls against return",
            "",
            "HULA sweeps the number N of highest-variance states it calls in; each penalty agent "
            "(one per call penalty c) is one point; the heuristics use HULA's moves with another "
            "ranking of states. Hollow markers are the authors' reported points.",
            "",
        ]
        for w in worlds:
            lines += [f"![calls vs return, {w}](figures/curves_{w}.png)", ""]
    lines += ["## What the learned variance buys over cheap heuristics", ""]
    for w, s in worlds.items():
        lines += [*_at_calls(w, s), ""]
    if results.get("rollouts") and figures:
        ro = results["rollouts"]
        lines += [
            "## Example rollouts (shortcut world)",
            "",
            f"![rollouts](figures/rollouts_{ro['world']}.png)",
            "",
            f"HULA: return {ro['hula']['return']:.0f} with {len(ro['hula']['calls'])} calls "
            f"({ro['hula']['outcome']}); penalty agent (c={ro['penalty_c']:g}): return "
            f"{ro['penalty']['return']:.0f} with {len(ro['penalty']['calls'])} calls "
            f"({ro['penalty']['outcome']}). One episode each is an illustration, not evidence; "
            "the curves above are the evidence.",
            "",
        ]
    lines += ["## Comparison with the authors' numbers", ""]
    for w, s in worlds.items():
        lines += [*_comparison(w, s), ""]
    lines += ["## Where we differ from the paper, and why", "", _differences(results["runs"])]
    path = out / "report.md"
    atomic_write(path, with_added_section(path, "\n".join(lines).rstrip() + "\n").encode())
    return path
