"""One run, start to finish, in whatever process executes it: train, then analyse.

:func:`execute` takes a task spec (plain JSON) and returns plain data: the run's record, the
bytes of its policy artifact and its timings. It writes nothing, so the same function serves a
local process pool and a Ray cluster without a shared file system; the driver stores the result.

The analysis is exact throughout: every world here has a transition table, and the partial
world is deterministic, so a memoryless window policy is a Markov chain over the true cells.
Monte Carlo points (the authors' method, 1000 episodes) sit beside the exact ones as a check.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

from hula_service import __version__
from hula_service.evaluate import analysis, montecarlo
from hula_service.evaluate.agreement import agreement_of
from hula_service.evaluate.asking import RULES, AskContext
from hula_service.evaluate.deployment import Rule, ask_in_top, hula_rule, penalty_rule
from hula_service.evaluate.exact import deploy_many
from hula_service.policies.policy import POLICY_FILE, WEIGHTS_FILE, Policy
from hula_service.reproduce.plan import RECORD_FORMAT, Task

AGREEMENT_NS = (5, 10)


def train_policy(task: Task) -> Policy:
    config = dict(task.config)
    if task.learner == "dqn":
        from hula_service.learn.dqn import DQNConfig
        from hula_service.learn.dqn import train as train_dqn

        config["hidden"] = tuple(config["hidden"])
        return train_dqn(DQNConfig(**config), progress=False)
    from hula_service.learn.tabular import TabularConfig
    from hula_service.learn.tabular import train as train_tabular

    return train_tabular(TabularConfig(**config), progress=False)


def _mc(policy: Policy, rule: Rule, horizon: int, episodes: int, seed: int) -> dict[str, Any]:
    mc = montecarlo.deployment(
        policy.world, rule, budget=None, horizon=horizon, episodes=episodes, seed=seed
    )
    return mc.as_dict()


def mc_seed(task: Task, index: int) -> int:
    """A Monte Carlo seed of its own for each point of each run."""
    words = [int(b, 16) for b in (task.key[-12:-6], task.key[-6:])]
    return int(np.random.SeedSequence([task.seed, index, *words]).generate_state(1)[0])


def q_gap(policy: Policy) -> NDArray[np.float64]:
    """``max Q - min Q`` over the four moves in every state (budgeted action advising)."""
    q = policy.q_values(policy.world.observation_table)[:, :4]
    gap: NDArray[np.float64] = RULES["qgap"].score(AskContext(q=q))
    return gap


def _on_free(values: NDArray[np.float64], free: NDArray[np.int64]) -> list[float]:
    out = np.zeros(len(values))
    out[free] = values[free]
    return [float(v) for v in out]


def analyse_hula(policy: Policy, task: Task) -> dict[str, Any]:
    """Agreement with the ground truth and the deployment curves of HULA and the heuristics."""
    world = policy.world
    spec = task.analysis
    horizon, mc_episodes = int(spec["horizon"]), int(spec["mc_episodes"])
    free = world.free_states
    _, moves, learned = policy.per_state()
    true = analysis.true_variance(policy)
    gap = q_gap(policy)
    mc_ns = {int(n) for n in spec["mc_ns"]}
    perm = np.random.default_rng(np.random.SeedSequence([task.seed, 11])).permutation(free)
    # Every rule of every curve, solved together: (curve, {"n": N} or {"p": p}, ask).
    rules: list[tuple[str, dict[str, Any], NDArray[np.float64]]] = []
    for n in spec["top_ns"]:
        rules.append(("hula", {"n": n}, hula_rule(policy, top_states=n).ask))
        rules.append(("qgap", {"n": n}, ask_in_top(gap, free, n)))
        rules.append(("oracle", {"n": n}, ask_in_top(true, free, n)))
        ask = np.zeros(world.n_states)
        ask[perm[:n]] = 1.0
        rules.append(("random_states", {"n": n}, ask))
    for p in spec["random_ps"]:
        ask = np.zeros(world.n_states)
        ask[free] = p
        rules.append(("random_p", {"p": p}, ask))
    asks = np.stack([a for _, _, a in rules])
    solved = deploy_many(world, np.tile(moves, (len(rules), 1)), asks, horizon=horizon)
    curves: dict[str, list[dict[str, Any]]] = {
        k: [] for k in ("hula", "qgap", "oracle", "random_states", "random_p")
    }
    for i, (curve, param, ask) in enumerate(rules):
        point = {**param, **solved.point(i)}
        if curve == "hula" and param["n"] in mc_ns:
            rule = Rule(name=f"top {param['n']}", moves=moves, ask=ask)
            seed = mc_seed(task, len(curves["hula"]))
            point["mc"] = _mc(policy, rule, horizon, mc_episodes, seed=seed)
        curves[curve].append(point)
    return {
        "agreement": agreement_of(learned, true, free, AGREEMENT_NS),
        "qgap_agreement": agreement_of(gap, true, free, AGREEMENT_NS),
        "maps": {
            "learned": _on_free(learned, free),
            "true": _on_free(true, free),
            "qgap": _on_free(gap, free),
        },
        "curves": curves,
    }


def analyse_penalty(policy: Policy, task: Task) -> dict[str, Any]:
    """The penalty agent's deployment point, with and without a per-episode cap on calls."""
    spec = task.analysis
    horizon = int(spec["horizon"])
    rule = penalty_rule(policy)
    world = policy.world
    point: dict[str, Any] = dict(deploy_many(world, rule.moves, rule.ask, horizon=horizon).point(0))
    point["call_states"] = len(rule.called_states())
    point["mc"] = _mc(policy, rule, horizon, int(spec["mc_episodes"]), seed=mc_seed(task, 0))
    caps = [int(k) for k in spec["budget_caps"]]
    capped = deploy_many(world, rule.moves, rule.ask, horizon=horizon, budget=max(caps, default=0))
    out: dict[str, Any] = {
        "point": point,
        "capped": [{"budget": k, **capped.point(0, min(k, horizon))} for k in caps],
    }
    if "authors_horizon" in spec:
        h = int(spec["authors_horizon"])
        out["authors_horizon"] = {
            "horizon": h,
            **deploy_many(world, rule.moves, rule.ask, horizon=h).point(0),
        }
    return out


def training_summary(policy: Policy) -> dict[str, Any]:
    """The trainer's statistics without wall times (they differ run to run)."""
    return {k: v for k, v in sorted(policy.stats.items()) if "wall" not in k}


def policy_files(policy: Policy) -> dict[str, bytes]:
    with tempfile.TemporaryDirectory(prefix="hula-policy-") as tmp:
        policy.save(tmp)
        return {name: (Path(tmp) / name).read_bytes() for name in (POLICY_FILE, WEIGHTS_FILE)}


def execute(spec: dict[str, Any]) -> dict[str, Any]:
    """Train and analyse one run; returns ``{"record", "files", "timing"}``.

    One BLAS thread throughout: OpenBLAS may split a matrix product differently for different
    thread counts, which changes the last bits of a DQN policy's Q-values and can reorder
    near-ties, so a run's numbers would depend on where it ran. Worker processes also get
    ``OPENBLAS_NUM_THREADS=1`` in their environment (:mod:`~hula_service.reproduce.runner`).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _execute(Task.from_spec(spec))


def _execute(task: Task) -> dict[str, Any]:
    start, cpu = time.perf_counter(), time.process_time()
    policy = train_policy(task)
    trained = time.perf_counter()
    training = training_summary(policy)
    if task.algo == "hula" and training.get("expert_calls", 0) != 0:
        raise RuntimeError(f"{task.label}: HULA called the expert during training")
    body = analyse_hula(policy, task) if task.algo == "hula" else analyse_penalty(policy, task)
    record = {
        "format": RECORD_FORMAT,
        "key": task.key,
        "package_version": __version__,
        "spec": task.spec(),
        "training": training,
        task.algo: body,
    }
    files = policy_files(policy)
    done = time.perf_counter()
    return {
        "record": record,
        "files": files,
        "timing": {
            "train_s": trained - start,
            "analysis_s": done - trained,
            "cpu_s": time.process_time() - cpu,
        },
    }
