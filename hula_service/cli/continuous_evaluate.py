"""``hula evaluate`` on a continuous-action policy: the deployment curve of HULA, random asking
and the twin critics' disagreement matched to mean calls per episode, the penalty agents of
``--penalty`` at the calls they make, and the learned variance against the Monte Carlo variance
(``--truth-states``). A penalty agent's own policy is scored at its own calls.

Evaluating rebuilds the policy's environment, which imports the modules its artifact names.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from hula_service.evaluate.curves import interval_text

DEFAULT_EPISODES = 100
DEFAULT_TARGETS = (1.0, 2.0)


def evaluate_continuous(args: argparse.Namespace, policy: Any) -> dict[str, Any]:
    from hula_envs.envargs import expert_for, import_targets
    from hula_service.evaluate.continuous import ContinuousEvaluator
    from hula_service.evaluate.continuous_truth import variance_truth

    if args.top_states is not None or args.exact or args.threshold is not None:
        raise ValueError(
            "a continuous policy is evaluated by Monte Carlo at matched mean calls (--at-calls): "
            "--top-states, --exact and --threshold apply to discrete policies"
        )
    import_targets(policy.env_spec, given_as=f"the env of {args.policy}")
    expert = expert_for(args.expert, policy.make_env)
    episodes = args.episodes or DEFAULT_EPISODES
    targets = tuple(args.at_calls) or DEFAULT_TARGETS
    penalties = [_penalty_agent(path, policy) for path in args.penalty or ()]
    rules: tuple[str, ...]
    if policy.algo == "penalty":
        if args.at_calls:
            raise ValueError("a penalty agent makes its own calls: --at-calls applies to HULA")
        if args.truth_states:
            raise ValueError(
                "--truth-states compares the robot alone's return with HULA's variance; a "
                "penalty agent's Q and variance include its calls: evaluate a HULA policy"
            )
        penalties, rules = [(args.policy, policy), *penalties], ()
    else:
        rules = ("hula", "random", "disagreement")
    evaluator = ContinuousEvaluator(policy, expert=expert)
    try:
        curve = evaluator.curve(
            targets if rules else (),
            episodes=episodes,
            calibration_episodes=max(10, episodes // 2),
            seed=args.seed,
            rules=rules,
            budget=args.budget,
            progress=True,
        )
    finally:
        evaluator.close()
    curve["penalty"] = []
    for path, agent in penalties:  # the same episodes, expert and budget
        scored = ContinuousEvaluator(agent, expert=expert, call_steps=evaluator.call_steps)
        try:
            run = scored.run("penalty", 0.0, episodes=episodes, seed=args.seed, budget=args.budget)
        finally:
            scored.close()
        cost = agent.settings.get("call_cost")
        curve["penalty"].append({"policy": path, "call_cost": cost, **run.as_dict()})
    truth = None
    if args.truth_states:
        truth = variance_truth(
            policy,
            states=args.truth_states,
            rollouts=args.truth_rollouts,
            seed=args.seed,
            progress=True,
        )
    result = {
        "policy": args.policy,
        "env": policy.name,
        "episodes": episodes,
        "seed": args.seed,
        **curve,
        "truth": truth,
    }
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        draw(result, args.plot)
    return result


def _penalty_agent(path: str, hula: Any) -> tuple[str, Any]:
    """A ``--penalty`` artifact: a continuous penalty agent of the same environment."""
    from hula_service.policies.artifact import load_policy
    from hula_service.policies.continuous import ContinuousPolicy
    from hula_service.policies.policy import PolicyError

    try:
        agent = load_policy(path)
    except (OSError, PolicyError) as exc:
        raise ValueError(f"--penalty {path}: {exc}") from None
    if not isinstance(agent, ContinuousPolicy) or agent.algo != "penalty":
        raise ValueError(f"--penalty {path}: not a continuous penalty agent ({agent.algo})")
    if agent.call_steps != hula.call_steps:
        raise ValueError(
            f"--penalty {path} learned calls of {agent.call_steps} steps, the evaluated "
            f"policy's last {hula.call_steps}: train both with the same --call-steps"
        )
    if agent.env_spec.to_json() != hula.env_spec.to_json():
        raise ValueError(
            f"--penalty {path} was trained on {agent.name} {agent.env_spec.to_json()}, "
            f"not on the evaluated policy's {hula.env_spec.to_json()}"
        )
    return path, agent


def print_continuous_summary(args: argparse.Namespace, policy: Any, result: dict[str, Any]) -> None:
    alone = result["never"]
    print(
        f"{policy.name}: {result['episodes']} episodes a rule (seed {result['seed']}), calls "
        f"of {result['call_steps']} steps; mean [95% interval]"
    )
    print(
        f"  robot alone          return {interval_text(alone['mean_return'])}   "
        f"failures {interval_text(alone['failure_rate'])}"
    )
    for p in result["points"]:
        print(
            f"  {p['rule']:<12} at {p['target_calls']:g}  return "
            f"{interval_text(p['mean_return'])}   calls {interval_text(p['mean_calls'])}   "
            f"failures {interval_text(p['failure_rate'])}"
        )
    for p in result.get("penalty", []):
        print(
            f"  penalty {p['call_cost']:<6g}       return "
            f"{interval_text(p['mean_return'])}   calls {interval_text(p['mean_calls'])}   "
            f"failures {interval_text(p['failure_rate'])}   ({p['policy']})"
        )
    truth = result.get("truth")
    if truth is not None:
        rho, ceiling = truth["spearman_variance"], truth.get("spearman_mc_halves")
        print(
            f"  variance vs Monte Carlo over {truth['states']} states "
            f"({truth['rollouts']} rollouts each): Spearman "
            + ("n/a" if rho is None else f"{rho:.3f}")
            + "; the Monte Carlo's two halves with each other "
            + ("n/a" if ceiling is None else f"{ceiling:.3f}")
            + " (its reliability)"
        )
    for flag, what in ((args.out, "result"), (args.plot, "deployment curve")):
        if flag:
            print(f"wrote the {what} to {flag}")


def draw(result: dict[str, Any], path: str) -> None:
    from hula_service.evaluate.continuous_figures import draw_calls_figure

    curves: dict[str, list[dict[str, Any]]] = {}
    for p in result["points"]:
        curves.setdefault(p["rule"], []).append(p)
    draw_calls_figure(
        curves,
        result["never"],
        path,
        title=f"{result['env']}: calls of {result['call_steps']} steps",
        penalty=result.get("penalty", []),
    )
