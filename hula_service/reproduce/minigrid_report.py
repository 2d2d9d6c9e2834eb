"""The MiniGrid suite's figure and report: ``minigrid.md`` and its section in ``report.md``.

The figure is the deployment plot of :func:`~hula_service.evaluate.curves.plot_deployment` and
every interval is written by :func:`~hula_service.evaluate.curves.interval_text`, as the
paper's report's; the section sits between the paper report's markers
(:data:`~hula_service.reproduce.report.SECTION_BEGIN`), replaced on a rerun.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hula_service.evaluate.curves import interval_text
from hula_service.reproduce.minigrid import RULES
from hula_service.reproduce.minigrid_plan import PENALTY_SEED
from hula_service.reproduce.report import SECTION_BEGIN, SECTION_END, added_section
from hula_service.reproduce.runner import atomic_write


def draw_figure(env_result: dict[str, Any], path: Path, *, seeds: int) -> Path:
    """Mean return against mean calls: HULA, random and Q-gap curves (95% intervals), the
    penalty agents labelled with their cost, the greedy point at 0 calls."""
    from hula_service.evaluate.curves import plot_deployment

    curve = env_result["curve"]
    return plot_deployment(
        {rule: curve["curves"][rule] for rule in RULES},
        path,
        title=f"{env_result['env']}: {seeds} seeds pooled, 95% intervals",
        baseline=curve["no_expert"]["mean_return"],
        baseline_at_zero=True,
        labelled=[(p, f"c={p['call_cost']:g}") for p in env_result["penalty"]],
        labelled_name="penalty agent (seed 0)",
        figsize=(6.4, 4.4),
    )


def markdown(result: dict[str, Any]) -> str:
    """The report section of a suite's result (``minigrid.json``)."""
    s = result["settings"]
    lines = [
        "## MiniGrid",
        "",
        f"DQN HULA at {s['seeds']} seeds and the DQN penalty baseline (seed {PENALTY_SEED}) per "
        f"environment; training episodes: {s['train_episodes'] or 'the trainer default'}; "
        f"{s['eval_episodes']} evaluation episodes per policy and rule (pooled over the seeds), "
        f"{s['calibration_episodes']} to match calls. Intervals are 95%.",
        "",
    ]
    if s["quick"]:
        lines += [
            "**Quick mode:** its few seeds and short training and evaluation cannot support the "
            "comparison; run without `--quick` for numbers to read.",
            "",
        ]
    for env_id, r in result["envs"].items():
        lines += [
            f"### {env_id}",
            "",
            "| mean calls | HULA | random | Q-gap | HULA - Q-gap, paired |",
            "|---|---|---|---|---|",
        ]
        for row in r["matched"]:
            cells = [
                f"{interval_text(row[k]['mean_return'])} ({row[k]['mean_calls']['mean']:.2f})"
                for k in RULES
            ]
            cells.append(interval_text(row["hula_minus_qgap"]["mean_return"], "+.4f"))
            lines.append(f"| {row['target_calls']:g} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "Cells: mean return [95% interval] (mean calls per episode at deployment); the "
            "intervals are over the pooled episodes, as if independent. The last column is "
            "HULA's return less the Q-gap's, episode by episode (both rules run the same "
            "episode seeds), with its 95% interval.",
            "",
        ]
        for row in r["matched"]:
            if all("per_run" in row[k] for k in RULES):
                seeds = "; ".join(
                    f"{k} " + " / ".join(f"{x['mean_return']:.3f}" for x in row[k]["per_run"])
                    for k in RULES
                )
                n = row["target_calls"]
                lines.append(f"- per trained seed at {n:g} call{'' if n == 1 else 's'}: {seeds}")
        lines += [
            "",
            "| penalty cost | return | calls at deployment | calls in training |",
            "|---|---|---|---|",
        ]
        for p in r["penalty"]:
            lines.append(
                f"| {p['call_cost']:g} | {interval_text(p['mean_return'])} | "
                f"{p['mean_calls']['mean']:.2f} | {p['training_calls']} |"
            )
        lines.append("")
        for row in r["matched"]:
            v = row["verdict"]
            n = row["target_calls"]
            lines.append(
                f"- at {n:g} call{'' if n == 1 else 's'}: {v['vs_random']}; {v['vs_qgap']}."
            )
        if r.get("figure"):
            lines += ["", f"![{env_id}: mean return against mean calls]({r['figure']})"]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def update_report(report: Path, section: str) -> bool:
    """Put ``section`` between the markers in ``report`` (replacing one that is there)."""
    if not report.is_file():
        return False
    text = report.read_text(encoding="utf-8")
    block = f"{SECTION_BEGIN}\n{section.rstrip()}\n{SECTION_END}\n"
    old = added_section(text)
    if old:
        at = text.find(old.rstrip("\n"))
        text = text[:at] + block + text[at + len(old.rstrip("\n")) :].lstrip("\n")
    else:
        text = text.rstrip("\n") + "\n\n" + block
    atomic_write(report, text.encode("utf-8"))
    return True
