"""The world model: parsing, the transition table, sampling, the expert and observations."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chisquare

from hula_envs import BUILTIN_WORLDS, Rewards, World, builtin_world, load_world
from hula_envs.cells import CHARS, DELTAS, FREE, GOAL, OBSTACLE, TRAP
from hula_envs.gridworld import GridWorldEnv
from hula_envs.maps import PARTIAL_MAP, SHORTCUT_MAP, TRAP_MAP

BUILTINS = sorted(BUILTIN_WORLDS)


def free_cells(text: str, rows: range | None = None) -> list[tuple[int, int]]:
    lines = text.strip("\n").split("\n")
    return [
        (r, c)
        for r, line in enumerate(lines)
        if rows is None or r in rows
        for c, ch in enumerate(line)
        if ch in ".S"
    ]


# --- the built-in worlds ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "shape", "text", "start_rows", "slip", "observation"),
    [
        ("trap", (10, 10), TRAP_MAP, None, 0.45, "position"),
        ("shortcut", (10, 10), SHORTCUT_MAP, range(3), 0.45, "position"),
        ("partial", (11, 16), PARTIAL_MAP, None, 0.0, "window"),
    ],
)
def test_builtin_sizes_and_starts(
    name: str,
    shape: tuple[int, int],
    text: str,
    start_rows: range | None,
    slip: float,
    observation: str,
) -> None:
    w = builtin_world(name)
    assert (w.rows, w.cols) == shape
    assert w.slip == slip
    assert w.observation == observation
    expected = free_cells(text, start_rows)
    assert sorted(w.starts or ()) == expected
    assert sorted(w.start_states.tolist()) == [r * w.cols + c for r, c in expected]
    assert w.start_distribution.sum() == pytest.approx(1.0)
    assert np.allclose(w.start_distribution[w.start_states], 1.0 / len(expected))
    if name == "shortcut":
        assert len(expected) == 26


def test_builtin_maps_match_reference() -> None:
    trap = builtin_world("trap")
    assert trap.grid[2, 2] == TRAP and trap.grid[9, 9] == GOAL and trap.grid[1, 6] == OBSTACLE
    assert (trap.grid == TRAP).sum() == 4 + 6
    shortcut = builtin_world("shortcut")
    assert shortcut.grid[9, 4] == GOAL and (shortcut.grid == TRAP).sum() == 12
    partial = builtin_world("partial")
    assert partial.grid[7, 15] == GOAL and not (partial.grid == TRAP).any()
    assert partial.window == 5 and partial.observation_shape == (5, 5)


@pytest.mark.parametrize("name", BUILTINS)
def test_rewards_of_builtins(name: str) -> None:
    w = builtin_world(name)
    goal = 198.0 if name == "partial" else 98.0
    assert w.rewards == Rewards(goal=goal)
    assert set(np.unique(w.move_reward[~w.terminal]).tolist()) <= {-2.0, -5.0, -102.0, goal}


# --- the transition table ---------------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTINS)
def test_table_rows_sum_to_one_and_match_moves(name: str) -> None:
    w = builtin_world(name)
    assert len(w.P) == w.n_states
    for s in range(w.n_states):
        assert len(w.P[s]) == 4
        for a in range(4):
            outcomes = w.P[s][a]
            assert sum(p for p, _, _, _ in outcomes) == pytest.approx(1.0, abs=1e-12)
            if w.terminal[s]:
                assert outcomes == [(1.0, s, 0.0, True)]
                continue
            # Outcome k is move k actually made, with probability action_move_probs[a, k].
            expected = [
                (
                    float(w.action_move_probs[a, k]),
                    int(w.move_next[s, k]),
                    float(w.move_reward[s, k]),
                    bool(w.move_terminated[s, k]),
                )
                for k in range(4)
                if w.action_move_probs[a, k] > 0
            ]
            assert outcomes == expected
            for p, nxt, reward, terminated in outcomes:
                assert type(p) is float and type(nxt) is int
                assert type(reward) is float and type(terminated) is bool


def reference_moves(w: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The move table cell by cell, as the world's definition reads."""
    rw = w.rewards
    nxt = np.zeros((w.n_states, 4), dtype=np.int64)
    reward = np.zeros((w.n_states, 4))
    terminated = np.zeros((w.n_states, 4), dtype=np.bool_)
    for s in range(w.n_states):
        r, c = divmod(s, w.cols)
        for d, (dr, dc) in enumerate(DELTAS):
            if w.grid[r, c] != FREE:
                nxt[s, d], terminated[s, d] = s, True
                continue
            nr, nc = r + dr, c + dc
            if not (0 <= nr < w.rows and 0 <= nc < w.cols):
                nxt[s, d], reward[s, d] = s, rw.boundary
                continue
            n, kind = nr * w.cols + nc, w.grid[nr, nc]
            if kind == OBSTACLE:
                nxt[s, d], reward[s, d] = s, rw.obstacle
            elif kind in (TRAP, GOAL):
                nxt[s, d], terminated[s, d] = n, True
                reward[s, d] = rw.trap if kind == TRAP else rw.goal
            else:
                nxt[s, d], reward[s, d] = n, rw.step
    return nxt, reward, terminated


def random_world(seed: int, observation: str = "position", window: int = 5) -> World:
    """A random map, starting from a few of the free cells that can reach a goal."""
    rng = np.random.default_rng(seed)
    rows, cols = (int(x) for x in rng.integers(2, 25, size=2))
    cells = rng.choice(list(".#TG"), size=(rows, cols), p=[0.7, 0.12, 0.1, 0.08])
    cells[0, 0], cells[0, 1] = ".", "G"  # at least one start
    kinds = np.vectorize(CHARS.get)(cells)
    reachable = sorted(cell for cell, d in bfs_distances(kinds).items() if d > 0)
    return World(
        map_text="\n".join("".join(row) for row in cells),
        slip=float(rng.random()),
        observation=observation,  # type: ignore[arg-type]
        window=window,
        starts=tuple(reachable[:: max(1, len(reachable) // 7)]),
    )


@pytest.mark.parametrize("seed", range(12))
def test_tables_match_cell_by_cell_reference(seed: int) -> None:
    """The tables (built with numpy) are the ones the definition gives cell by cell."""
    w = random_world(seed, "window", window=3 + 2 * (seed % 3))
    nxt, reward, terminated = reference_moves(w)
    assert np.array_equal(w.move_next, nxt) and w.move_next.dtype == np.int64
    assert np.array_equal(w.move_reward, reward) and w.move_reward.dtype == np.float64
    assert np.array_equal(w.move_terminated, terminated)
    # Windows: the cells around the agent, read straight off a padded grid.
    h = w.window // 2
    codes = {FREE: 0.0, OBSTACLE: -1.0, TRAP: -2.0, GOAL: 1.0}
    for s in range(w.n_states):
        r, c = w.cell_of(s)
        expected = [
            [
                codes[int(w.grid[i, j])] if 0 <= i < w.rows and 0 <= j < w.cols else -5.0
                for j in range(c - h, c + h + 1)
            ]
            for i in range(r - h, r + h + 1)
        ]
        assert w.observation_table[s].tolist() == expected
    assert w.observation_table.dtype == np.float32 and w.observation_table.flags.c_contiguous
    # Expert distances are the BFS distances over free cells.
    expected_distance = np.full(w.n_states, -1)
    for cell, d in bfs_distances(w.grid).items():
        expected_distance[w.state_of(*cell)] = d
    assert np.array_equal(w.goal_distance, expected_distance)
    position = random_world(seed)
    assert position.observation_table.tolist() == [
        list(position.cell_of(s)) for s in range(position.n_states)
    ]


def test_transition_table_is_built_on_first_use() -> None:
    w = builtin_world("trap")
    assert "P" not in vars(w)
    table = w.P
    assert w.P is table and len(table) == w.n_states


def test_sample_starts_matches_sample_start() -> None:
    w = builtin_world("shortcut")
    u = np.random.default_rng(3).random(5000)
    u[:3] = [0.0, np.nextafter(1.0, 0.0), 0.5]
    one = [w.sample_start(float(x)) for x in u]
    assert w.sample_starts(u).tolist() == one
    assert sorted(set(one)) == sorted(w.start_states.tolist())
    assert one[0] == w.start_states[0] and one[1] == w.start_states[-1]


def test_move_effects() -> None:
    w = World(map_text="...\n.#T\n..G\n", slip=0.0)
    s = w.state_of
    assert w.move_next[s(0, 0), 0] == s(0, 0) and w.move_reward[s(0, 0), 0] == -2.0  # boundary
    assert w.move_next[s(0, 1), 1] == s(0, 1) and w.move_reward[s(0, 1), 1] == -5.0  # obstacle
    assert w.move_next[s(0, 2), 1] == s(1, 2) and w.move_reward[s(0, 2), 1] == -102.0
    assert w.move_terminated[s(0, 2), 1]
    assert w.move_next[s(2, 1), 3] == s(2, 2) and w.move_reward[s(2, 1), 3] == 98.0
    assert w.move_terminated[s(2, 1), 3]
    assert w.move_next[s(0, 0), 3] == s(0, 1) and w.move_reward[s(0, 0), 3] == -2.0
    assert not w.move_terminated[s(0, 0), 3]


def test_slip_probabilities() -> None:
    w = builtin_world("trap")
    assert w.action_move_probs[0, 0] == pytest.approx(0.55 + 0.45 / 4)
    assert w.action_move_probs[0, 1] == pytest.approx(0.45 / 4)
    assert np.allclose(w.action_move_probs.sum(axis=1), 1.0)
    assert np.allclose(builtin_world("partial").action_move_probs, np.eye(4))


def test_sample_move_follows_cdf() -> None:
    w = builtin_world("trap")
    u = np.random.default_rng(0).random(200_000)
    for a in range(4):
        moves = np.array([w.sample_move(a, x) for x in u[:20_000]])
        freq = np.bincount(moves, minlength=4) / len(moves)
        assert np.allclose(freq, w.action_move_probs[a], atol=0.015)
        vec = w.sample_moves(np.full(len(u[:20_000]), a), u[:20_000])
        assert np.array_equal(vec, moves)


def expected_next_counts(w: World, s: int, a: int, n: int) -> dict[int, float]:
    counts: dict[int, float] = {}
    for p, nxt, _, _ in w.P[s][a]:
        counts[nxt] = counts.get(nxt, 0.0) + p * n
    return counts


@pytest.mark.parametrize(
    ("name", "cell", "action"),
    [
        ("trap", (0, 0), 0),  # corner: two moves bump the boundary
        ("trap", (4, 4), 1),  # down into a trap block
        ("trap", (2, 7), 3),  # next to an obstacle
        ("shortcut", (4, 4), 1),  # the alley's mouth
        ("shortcut", (8, 4), 1),  # next to the goal
    ],
)
def test_env_step_matches_table_chisquare(name: str, cell: tuple[int, int], action: int) -> None:
    env = GridWorldEnv(name)
    w = env.world
    s = w.state_of(*cell)
    env.reset(seed=1234)
    n = 20_000
    counts: dict[int, int] = {}
    rewards: dict[int, set[float]] = {}
    for _ in range(n):
        env.state = s
        _, reward, terminated, truncated, info = env.step(action)
        nxt = info["state"]
        counts[nxt] = counts.get(nxt, 0) + 1
        rewards.setdefault(nxt, set()).add(float(reward))
        assert not truncated
        assert terminated == bool(w.terminal[nxt])
    expected = expected_next_counts(w, s, action, n)
    assert set(counts) <= set(expected)
    keys = sorted(expected)
    observed = [counts.get(k, 0) for k in keys]
    result = chisquare(observed, [expected[k] for k in keys])
    assert result.pvalue > 1e-3, (observed, expected)
    for nxt, seen in rewards.items():
        allowed = {r for _, n2, r, _ in w.P[s][action] if n2 == nxt}
        assert seen <= allowed


# --- the expert -------------------------------------------------------------------------------


def bfs_distances(grid: np.ndarray) -> dict[tuple[int, int], int]:
    """Moves from each cell to the nearest goal over free cells, written independently."""
    rows, cols = grid.shape
    dist: dict[tuple[int, int], int] = {}
    queue: deque[tuple[int, int]] = deque()
    for r in range(rows):
        for c in range(cols):
            if grid[r, c] == GOAL:
                dist[(r, c)] = 0
                queue.append((r, c))
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nr, nc = r + dr, c + dc
            inside = 0 <= nr < rows and 0 <= nc < cols
            if inside and grid[nr, nc] == FREE and (nr, nc) not in dist:
                dist[(nr, nc)] = dist[(r, c)] + 1
                queue.append((nr, nc))
    return dist


@pytest.mark.parametrize("name", BUILTINS)
def test_expert_paths_are_shortest_and_safe(name: str) -> None:
    w = builtin_world(name)
    dist = bfs_distances(w.grid)
    for s in w.free_states.tolist():
        cell = w.cell_of(s)
        assert w.goal_distance[s] == dist[cell]
        state, steps = s, 0
        while not w.terminal[state]:
            move = int(w.expert_action[state])
            assert 0 <= move < 4
            nxt = int(w.move_next[state, move])
            assert w.grid[w.cell_of(nxt)] != TRAP
            assert nxt != state, "the expert never bumps"
            if w.grid[w.cell_of(nxt)] == FREE:
                assert dist[w.cell_of(nxt)] == dist[w.cell_of(state)] - 1
            state, steps = nxt, steps + 1
            assert steps <= dist[cell]
        assert w.grid[w.cell_of(state)] == GOAL
        assert steps == dist[cell]


def test_expert_avoids_traps_when_shorter_path_crosses_them() -> None:
    w = World(map_text="S.T.G\n.....\n", slip=0.0)
    # Going right would cross the trap; the safe way drops to row 1.
    state = w.state_of(0, 0)
    path = []
    while not w.terminal[state]:
        state = int(w.move_next[state, w.expert_action[state]])
        path.append(w.cell_of(state))
    assert (0, 2) not in path and path[-1] == (0, 4)
    assert len(path) == 6


def test_no_expert_states_listed() -> None:
    # With explicit starts, a free pocket walled off from the goal is allowed: no expert move.
    w = World(map_text=".#..G\n.#...\n", starts=((0, 2),))
    assert sorted(w.no_expert_states.tolist()) == [w.state_of(0, 0), w.state_of(1, 0)]
    assert (w.expert_action[w.no_expert_states] == -1).all()


# --- parsing and validation -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("...\n..\n..G\n", r"line 2: row has 2 cells but the first row has 3"),
        ("\n\n...\n..G\n.\n", r"line 5: row has 1 cells"),
        ("...\n.x.\n..G\n", r"line 2, column 2: unknown map character 'x'"),
        ("..\u00e9\nG..\n", r"line 1, column 3: unknown map character '\u00e9'"),
        ("S.G\n.\t.\n", r"line 2, column 2: unknown map character '\\t'"),
        ("...\n...\n", r"no goal"),
        ("S#.\n##G\n", r"line 1, column 1: no goal is reachable"),
        ("\n\nS.T\n..T\nTTG\n", r"line 3, column 1: no goal is reachable .*trap"),
        ("...\n.##\n.#G\n", r"line 1, column 1: no goal is reachable"),
        ("#G#\n", r"no start"),
        ("", r"map is empty"),
        ("\n  \n\n", r"map is empty"),
        ("." * 257 + "G\n", r"at most 256 x 256"),
        (".\n" * 257 + "G\n", r"at most 256 x 256"),
    ],
)
def test_bad_maps(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        World(map_text=text)


def test_largest_map_allowed() -> None:
    text = "\n".join(["." * 256] * 255 + ["." * 255 + "G"])
    w = World(map_text=text, slip=0.0)
    assert (w.rows, w.cols) == (256, 256)


def test_map_text_must_be_a_string() -> None:
    with pytest.raises(ValueError, match="must be a string"):
        World(map_text=123)  # type: ignore[arg-type]


@pytest.mark.parametrize("slip", [-0.1, 1.5, "0.2", None, float("nan")])
def test_bad_slip(slip: object) -> None:
    with pytest.raises(ValueError, match="slip"):
        World(map_text="..G\n", slip=slip)  # type: ignore[arg-type]


@pytest.mark.parametrize("window", [1, 2, 4, 0, -3, 3.0, True, "5"])
def test_bad_window(window: object) -> None:
    with pytest.raises(ValueError, match="window"):
        World(map_text="..G\n", observation="window", window=window)  # type: ignore[arg-type]


def test_bad_observation_and_rewards() -> None:
    with pytest.raises(ValueError, match="observation"):
        World(map_text="..G\n", observation="pixels")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="rewards"):
        World(map_text="..G\n", rewards={"goal": 1.0})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="goal"):
        Rewards(goal=float("inf"))
    with pytest.raises(ValueError, match="unknown reward"):
        Rewards.from_dict({"gold": 1.0})


def test_bad_starts() -> None:
    with pytest.raises(ValueError, match="outside"):
        World(map_text="..G\n", starts=((3, 0),))
    with pytest.raises(ValueError, match="not a free cell"):
        World(map_text=".#G\n", starts=((0, 1),))
    with pytest.raises(ValueError, match="empty"):
        World(map_text="..G\n", starts=())


def test_unknown_builtin() -> None:
    with pytest.raises(ValueError, match="unknown world 'lava'"):
        builtin_world("lava")
    with pytest.raises(ValueError, match="unknown world 'lava'"):
        load_world("lava")


# --- user maps and loading --------------------------------------------------------------------


def test_user_map_with_start_cells() -> None:
    w = load_world("S..\n.#.\nS.G\n", slip=0.2)
    assert w.starts == ((0, 0), (2, 0))
    assert sorted(w.start_states.tolist()) == [0, 6]
    assert w.slip == 0.2 and w.name == "custom"
    assert w.grid[0, 0] == FREE
    assert "S" in w.draw()


def test_user_map_without_start_cells_starts_everywhere() -> None:
    w = load_world("...\n.#.\n..G\n")
    assert len(w.start_states) == 7


def test_load_world_from_file(tmp_path: Path) -> None:
    path = tmp_path / "corridor.txt"
    path.write_text("S...G\n", encoding="utf-8")
    for source in (path, str(path)):
        w = load_world(source, slip=0.0)
        assert (w.rows, w.cols) == (1, 5)
        assert w.name == "corridor"
        assert w.start_states.tolist() == [0]
    with pytest.raises(ValueError, match="no such map file"):
        load_world(tmp_path / "missing.txt")


def test_load_world_builtin_and_overrides() -> None:
    w = load_world("trap", slip=0.1)
    assert w.slip == 0.1 and w.name == "trap"
    same = load_world(w)
    assert same is w


def test_spec_round_trip() -> None:
    w = builtin_world("shortcut", slip=0.3)
    again = World.from_spec(w.spec())
    assert again.slip == 0.3 and again.starts == w.starts
    assert np.array_equal(again.move_next, w.move_next)
    assert again.rewards == w.rewards


# --- observations -----------------------------------------------------------------------------


def test_window_codes() -> None:
    w = World(map_text="#.\nTG\n", observation="window", window=3, starts=((0, 1),))
    obs = w.observe(w.state_of(0, 1))
    assert obs.dtype == np.float32 and obs.shape == (3, 3)
    expected = np.array(
        [
            [-5, -5, -5],  # above the map
            [-1, 0, -5],  # obstacle, the agent's free cell, beyond the right edge
            [-2, 1, -5],  # trap, goal
        ],
        dtype=np.float32,
    )
    assert np.array_equal(obs, expected)


def test_window_of_partial_world() -> None:
    w = builtin_world("partial")
    obs = w.observe(w.state_of(7, 14))
    assert obs.shape == (5, 5)
    assert obs[2, 3] == 1.0  # the goal, one cell right
    assert (obs[:, 4] == -5.0).all()  # beyond the map's right edge
    # The two corridors (rows 3 and 7) look alike from inside, near their junction.
    for col in (9, 10, 11):
        assert np.array_equal(w.observe(w.state_of(3, col)), w.observe(w.state_of(7, col)))
    assert w.goal_distance[w.state_of(3, 11)] > w.goal_distance[w.state_of(7, 11)]


def test_position_observations() -> None:
    w = builtin_world("trap")
    obs = w.observe(w.state_of(3, 7))
    assert obs.tolist() == [3, 7] and obs.dtype == np.int64


@pytest.mark.parametrize("name", BUILTINS)
def test_observe_returns_fresh_array(name: str) -> None:
    w = builtin_world(name)
    s = int(w.start_states[0])
    first = w.observe(s)
    before = first.copy()
    first[...] = 99
    assert np.array_equal(w.observe(s), before)
    assert w.observe(s) is not w.observe(s)


def test_deltas_match_action_names() -> None:
    assert DELTAS == ((-1, 0), (1, 0), (0, -1), (0, 1))
