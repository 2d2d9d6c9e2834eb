"""The world model: a grid parsed from text, its dynamics, transition table and expert.

Pure numpy: the Gymnasium and PettingZoo environments, the trainers and the exact analysis all
read the same :class:`World`, so what ``step`` samples is exactly what exact evaluation solves.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from hula_envs.cells import (
    CHARS,
    FREE,
    GOAL,
    KIND_CHARS,
    OBSTACLE,
    OUTSIDE_CODE,
    TRAP,
    WINDOW_CODES,
)
from hula_envs.expert import neighbours, shortest_safe_moves
from hula_envs.maps import BUILTIN_WORLDS

DEFAULT_MAX_EPISODE_STEPS = 200
"""The horizon of a world from a user's map."""

MAX_SIDE = 256
N_MOVES = 4

ObservationKind = Literal["position", "window"]

_VALID_CHARS = frozenset(CHARS)
_KIND_OF_BYTE = np.zeros(256, dtype=np.uint8)
for _ch, _kind in CHARS.items():
    _KIND_OF_BYTE[ord(_ch)] = _kind

Outcome = tuple[float, int, float, bool]
"""``(probability, next_state, reward, terminated)``, as in Gymnasium's FrozenLake."""


@dataclass(frozen=True)
class Rewards:
    """Rewards of one move, each the total the agent receives (reference section 2)."""

    step: float = -2.0
    """Moving onto a free cell."""
    boundary: float = -2.0
    """Bumping the map's edge; the agent stays."""
    obstacle: float = -5.0
    """Bumping an obstacle; the agent stays."""
    trap: float = -102.0
    """Entering a trap; the episode ends."""
    goal: float = 98.0
    """Entering the goal; the episode ends."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"reward {name!r} must be a finite number, got {value!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Rewards:
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown reward fields: {sorted(unknown)}")
        return cls(**{k: float(v) for k, v in data.items()})


def _parse_grid(text: str) -> tuple[NDArray[np.uint8], list[tuple[int, int]]]:
    """Parse map text into cell kinds and the cells marked ``S``; errors name line and column."""
    if not isinstance(text, str):
        raise ValueError(f"map text must be a string, got {type(text).__name__}")
    raw = text.split("\n")
    numbered = [(i + 1, line.rstrip("\r \t")) for i, line in enumerate(raw)]
    while numbered and not numbered[0][1]:
        numbered.pop(0)
    while numbered and not numbered[-1][1]:
        numbered.pop()
    if not numbered:
        raise ValueError("map is empty: give at least one row of cells")
    width = len(numbered[0][1])
    if len(numbered) > MAX_SIDE or width > MAX_SIDE:
        raise ValueError(
            f"map is {len(numbered)} x {width}; at most {MAX_SIDE} x {MAX_SIDE} cells are supported"
        )
    for lineno, line in numbered:
        if len(line) != width:
            raise ValueError(
                f"line {lineno}: row has {len(line)} cells but the first row has {width} "
                f"(rows must all be the same length)"
            )
        if not _VALID_CHARS.issuperset(line):
            c, ch = next((c, ch) for c, ch in enumerate(line) if ch not in CHARS)
            raise ValueError(
                f"line {lineno}, column {c + 1}: unknown map character {ch!r} "
                f"(use . free, # obstacle, T trap, G goal, S start)"
            )
    # Every character is one of CHARS now, all ASCII: one byte per cell.
    codes = np.frombuffer("".join(line for _, line in numbered).encode("ascii"), dtype=np.uint8)
    grid = _KIND_OF_BYTE[codes].reshape(len(numbered), width)
    rr, cc = np.divmod(np.flatnonzero(codes == ord("S")), width)
    starts = list(zip(rr.tolist(), cc.tolist(), strict=True))
    return grid, starts


@dataclass(frozen=True)
class _Lines:
    """Maps grid rows back to the line numbers of the text they came from."""

    first: int

    def where(self, r: int, c: int) -> str:
        return f"line {self.first + r}, column {c + 1}"


def _first_line(text: str) -> int:
    for i, line in enumerate(text.split("\n")):
        if line.strip():
            return i + 1
    return 1


@dataclass(eq=False)
class World:
    """A grid world with slip, its transition table, observations and expert.

    States are cell indices ``row * cols + col``. Goal, trap and obstacle cells are absorbing:
    the agent never stands on them, and the table gives them one terminal self-loop.

    Arguments:
        map_text: the map (``.`` free, ``#`` obstacle, ``T`` trap, ``G`` goal, ``S`` start).
        slip: probability that the chosen move is replaced by one drawn uniformly from all four.
        rewards: the reward of each kind of move.
        observation: ``"position"`` gives ``(row, col)``; ``"window"`` the square of cells centred
            on the agent, ``window`` cells wide.
        window: side of the window, odd and >= 3.
        starts: start cells; by default the cells marked ``S``, or every free cell if none is.
        name: a label for listings and artifacts.
    """

    map_text: str
    slip: float = 0.45
    rewards: Rewards = field(default_factory=Rewards)
    observation: ObservationKind = "position"
    window: int = 5
    starts: tuple[tuple[int, int], ...] | None = None
    name: str = "custom"

    def __post_init__(self) -> None:
        if (
            not isinstance(self.slip, int | float)
            or isinstance(self.slip, bool)
            or not 0.0 <= self.slip <= 1.0
        ):
            raise ValueError(f"slip must be a probability in [0, 1], got {self.slip!r}")
        self.slip = float(self.slip)
        if self.observation not in ("position", "window"):
            raise ValueError(
                f"observation must be 'position' or 'window', got {self.observation!r}"
            )
        if (
            not isinstance(self.window, int)
            or isinstance(self.window, bool)
            or self.window < 3
            or self.window % 2 == 0
        ):
            raise ValueError(f"window must be an odd integer >= 3, got {self.window!r}")
        if not isinstance(self.rewards, Rewards):
            raise ValueError("rewards must be a hula_envs.Rewards")
        grid, marked = _parse_grid(self.map_text)
        lines = _Lines(_first_line(self.map_text))
        self.grid: NDArray[np.uint8] = grid
        self.rows, self.cols = (int(x) for x in grid.shape)
        self.n_states = self.rows * self.cols
        if not (grid == GOAL).any():
            raise ValueError("map has no goal: mark at least one cell with 'G'")
        start_cells = self._start_cells(marked, lines)
        nbr = neighbours(self.rows, self.cols)
        self.expert_action, self.goal_distance = shortest_safe_moves(grid, nbr)
        self.start_states: NDArray[np.int64] = np.array(
            [r * self.cols + c for r, c in start_cells], dtype=np.int64
        )
        unreachable = np.flatnonzero(self.goal_distance[self.start_states] < 0)
        if unreachable.size:
            r, c = start_cells[int(unreachable[0])]
            raise ValueError(
                f"{lines.where(r, c)}: no goal is reachable from this start cell "
                f"without entering a trap"
            )
        self.starts = tuple(start_cells)
        self.start_distribution: NDArray[np.float64] = np.zeros(self.n_states)
        self.start_distribution[self.start_states] = 1.0 / len(self.start_states)
        kinds = grid.reshape(-1)
        self.terminal: NDArray[np.bool_] = kinds != FREE
        """States the agent never occupies: goals, traps and obstacles."""
        self.no_expert_states: NDArray[np.int64] = np.flatnonzero(
            (kinds == FREE) & (self.expert_action < 0)
        )
        """Free states with no safe path to a goal (the expert has no move there)."""
        self._build_moves(kinds, nbr)
        self._build_table()
        self._build_observations()

    def _start_cells(self, marked: list[tuple[int, int]], lines: _Lines) -> list[tuple[int, int]]:
        if self.starts is not None:
            cells = []
            for cell in self.starts:
                if len(cell) != 2:
                    raise ValueError(f"start cell must be (row, col), got {cell!r}")
                r, c = int(cell[0]), int(cell[1])
                if not (0 <= r < self.rows and 0 <= c < self.cols):
                    raise ValueError(
                        f"start cell {(r, c)} is outside the {self.rows}x{self.cols} map"
                    )
                if self.grid[r, c] != FREE:
                    raise ValueError(f"{lines.where(r, c)}: start cell {(r, c)} is not a free cell")
                cells.append((r, c))
            if not cells:
                raise ValueError("starts is empty: give at least one start cell")
            return sorted(set(cells))
        if marked:
            return marked
        rr, cc = np.nonzero(self.grid == FREE)
        free = list(zip(rr.tolist(), cc.tolist(), strict=True))
        if not free:
            raise ValueError("map has no start: it has no free cell ('.' or 'S')")
        return free

    def _build_moves(self, kinds: NDArray[np.uint8], nbr: NDArray[np.int64]) -> None:
        """The unslipped effect of each move from each state (``nbr``: :func:`neighbours`)."""
        rw = self.rewards
        here = np.broadcast_to(np.arange(self.n_states, dtype=np.int64)[:, None], nbr.shape)
        inside = nbr >= 0
        target = np.where(inside, nbr, here)
        kind = np.where(inside, kinds[target], OBSTACLE)  # beyond the edge: stay, like a block
        source_free = (kinds == FREE)[:, None]
        stays = ~inside | (kind == OBSTACLE)
        self.move_next: NDArray[np.int64] = np.where(source_free & ~stays, target, here)
        self.move_reward: NDArray[np.float64] = np.where(
            source_free,
            np.select(
                [~inside, kind == OBSTACLE, kind == TRAP, kind == GOAL],
                [rw.boundary, rw.obstacle, rw.trap, rw.goal],
                rw.step,
            ),
            0.0,
        ).astype(np.float64)
        self.move_terminated: NDArray[np.bool_] = ~source_free | (
            inside & ((kind == TRAP) | (kind == GOAL))
        )

    def _build_table(self) -> None:
        """Outcome ``k`` of action ``a`` is the move actually made, ``k``, after slip."""
        probs = np.full((N_MOVES, N_MOVES), self.slip / N_MOVES)
        probs[np.arange(N_MOVES), np.arange(N_MOVES)] += 1.0 - self.slip
        self.action_move_probs: NDArray[np.float64] = probs
        """``[a, k]``: probability that choosing ``a`` makes move ``k``."""
        cum = np.cumsum(probs, axis=1)
        cum[:, -1] = 1.0
        self.action_move_cdf: NDArray[np.float64] = cum
        # The first three thresholds of each action's cdf, one contiguous array each.
        self._cdf_columns = tuple(np.ascontiguousarray(cum[:, k]) for k in range(N_MOVES - 1))

    @functools.cached_property
    def P(self) -> list[list[list[Outcome]]]:
        """``P[s][a]``: the outcomes ``(probability, next_state, reward, terminated)``.

        FrozenLake's table, built on first use from the arrays it is made of: outcome ``k`` of
        action ``a`` in state ``s`` has probability ``action_move_probs[a, k]`` and leads to
        ``move_next[s, k]`` with ``move_reward[s, k]`` and ``move_terminated[s, k]`` (a terminal
        state has the one self-loop ``(1.0, s, 0.0, True)``).
        """
        probs = self.action_move_probs.tolist()
        support = [[k for k in range(N_MOVES) if probs[a][k] > 0.0] for a in range(N_MOVES)]
        nxt = self.move_next.tolist()
        rew = self.move_reward.tolist()
        term = self.move_terminated.tolist()
        table: list[list[list[Outcome]]] = []
        for s, is_terminal in enumerate(self.terminal.tolist()):
            if is_terminal:
                table.append([[(1.0, s, 0.0, True)] for _ in range(N_MOVES)])
                continue
            n, r, t = nxt[s], rew[s], term[s]
            table.append(
                [[(probs[a][k], n[k], r[k], t[k]) for k in support[a]] for a in range(N_MOVES)]
            )
        return table

    def _build_observations(self) -> None:
        if self.observation == "position":
            rc = np.stack(np.divmod(np.arange(self.n_states), self.cols), axis=1)
            self.observation_table: NDArray[Any] = rc.astype(np.int64)
            return
        h = self.window // 2
        codes = np.array([WINDOW_CODES[k] for k in sorted(WINDOW_CODES)], dtype=np.float32)
        padded = np.full((self.rows + 2 * h, self.cols + 2 * h), OUTSIDE_CODE, dtype=np.float32)
        padded[h : h + self.rows, h : h + self.cols] = codes[self.grid]
        windows = np.lib.stride_tricks.sliding_window_view(padded, (self.window, self.window))
        self.observation_table = np.ascontiguousarray(
            windows.reshape(self.n_states, self.window, self.window)
        )

    # --- sampling -------------------------------------------------------------------------------

    def sample_move(self, action: int, u: float) -> int:
        """The move actually made when choosing ``action``, given a uniform draw ``u`` in [0, 1)."""
        cdf = self.action_move_cdf[action]
        k = 0
        while k < N_MOVES - 1 and u >= cdf[k]:
            k += 1
        return k

    def sample_moves(self, actions: NDArray[np.int64], u: NDArray[np.float64]) -> NDArray[np.int64]:
        """Vectorized :meth:`sample_move`: the same move for the same action and ``u``."""
        # The cdf rises, so the move is the number of thresholds below it that u reaches.
        a = np.asarray(actions)
        first, *rest = self._cdf_columns
        moves: NDArray[np.int64] = np.greater_equal(u, first.take(a)).astype(np.int64)
        for column in rest:
            moves += np.greater_equal(u, column.take(a))
        return moves

    def sample_start(self, u: float) -> int:
        """The start state drawn by a uniform ``u`` in [0, 1): ``start_states[floor(u * n)]``."""
        n = len(self.start_states)
        return int(self.start_states[min(int(u * n), n - 1)])

    def sample_starts(self, u: NDArray[np.float64]) -> NDArray[np.int64]:
        """Vectorized :meth:`sample_start` (the same state for the same ``u``)."""
        n = len(self.start_states)
        starts: NDArray[np.int64] = self.start_states[np.minimum((u * n).astype(np.int64), n - 1)]
        return starts

    # --- observations ---------------------------------------------------------------------------

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return tuple(int(x) for x in self.observation_table.shape[1:])

    def observe(self, state: int) -> NDArray[Any]:
        """The observation of ``state``, always a fresh array."""
        obs: NDArray[Any] = self.observation_table[state].copy()
        return obs

    def state_of(self, row: int, col: int) -> int:
        return row * self.cols + col

    def cell_of(self, state: int) -> tuple[int, int]:
        r, c = divmod(int(state), self.cols)
        return r, c

    @property
    def max_episode_steps(self) -> int:
        """The episode horizon: the authors' limit for a built-in map, else
        :data:`DEFAULT_MAX_EPISODE_STEPS` (the same map with other settings keeps its limit)."""
        text = self.map_text.strip()
        for builtin in BUILTIN_WORLDS.values():
            if builtin.map_text.strip() == text:
                return builtin.max_episode_steps
        return DEFAULT_MAX_EPISODE_STEPS

    @property
    def free_states(self) -> NDArray[np.int64]:
        """States the agent can stand on, in row-major order."""
        return np.flatnonzero(~self.terminal)

    # --- text and specs -------------------------------------------------------------------------

    def draw(self, marks: Mapping[int, str] | None = None) -> str:
        """The map as text, with ``marks`` (state -> character) drawn over it."""
        chars = [[KIND_CHARS[int(k)] for k in row] for row in self.grid]
        for s in self.start_states:
            r, c = self.cell_of(int(s))
            if len(self.start_states) < len(self.free_states):
                chars[r][c] = "S"
        for s, ch in (marks or {}).items():
            r, c = self.cell_of(s)
            chars[r][c] = ch
        return "\n".join("".join(row) for row in chars) + "\n"

    def spec(self) -> dict[str, Any]:
        """A JSON-ready description from which :meth:`from_spec` rebuilds this world."""
        return {
            "name": self.name,
            "map_text": self.map_text,
            "slip": self.slip,
            "rewards": asdict(self.rewards),
            "observation": self.observation,
            "window": self.window,
            "starts": [list(c) for c in self.starts or ()],
        }

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> World:
        if not isinstance(spec, Mapping):
            raise ValueError("world spec must be a JSON object")
        allowed = {"name", "map_text", "slip", "rewards", "observation", "window", "starts"}
        unknown = set(spec) - allowed
        if unknown:
            raise ValueError(f"unknown world spec fields: {sorted(unknown)}")
        if "map_text" not in spec:
            raise ValueError("world spec lacks 'map_text'")
        starts = spec.get("starts")
        return cls(
            map_text=spec["map_text"],
            slip=spec.get("slip", 0.45),
            rewards=Rewards.from_dict(spec.get("rewards", {})),
            observation=spec.get("observation", "position"),
            window=spec.get("window", 5),
            starts=tuple(tuple(c) for c in starts) if starts else None,
            name=str(spec.get("name", "custom")),
        )


def builtin_world(name: str, **overrides: Any) -> World:
    """One of the paper's worlds (``trap``, ``shortcut``, ``partial``), optionally changed."""
    if name not in BUILTIN_WORLDS:
        raise ValueError(f"unknown world {name!r}; built-in worlds are {sorted(BUILTIN_WORLDS)}")
    b = BUILTIN_WORLDS[name]
    grid, _ = _parse_grid(b.map_text)
    starts: Iterable[tuple[int, int]] | None = None
    if b.start_rows is not None:
        starts = [(r, c) for r in b.start_rows for c in range(grid.shape[1]) if grid[r, c] == FREE]
    kwargs: dict[str, Any] = {
        "map_text": b.map_text,
        "slip": b.slip,
        "rewards": Rewards(goal=b.goal_reward),
        "observation": b.observation,
        "starts": tuple(starts) if starts is not None else None,
        "name": b.name,
    }
    kwargs.update(overrides)
    return World(**kwargs)


def load_world(source: str | Path | World, **overrides: Any) -> World:
    """A world from a built-in name, a map file's path, map text, or a :class:`World` itself."""
    if isinstance(source, World):
        if overrides:
            raise ValueError(
                f"cannot apply {sorted(overrides)} to an existing World; build a new one instead"
            )
        return source
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source):
        name = str(source)
        if name in BUILTIN_WORLDS:
            return builtin_world(name, **overrides)
        path = Path(name)
        if not path.is_file():
            raise ValueError(
                f"unknown world {name!r}: not a built-in ({', '.join(sorted(BUILTIN_WORLDS))}) "
                f"and no such map file"
            )
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"cannot read map file {name!r}: {exc}") from exc
        overrides.setdefault("name", path.stem)
        return World(map_text=text, **overrides)
    return World(map_text=source, **overrides)


WORLD_ARGUMENTS = ("slip", "rewards", "observation", "window", "starts", "name")
"""The keyword arguments an environment passes on to its :class:`World`."""


def make_world(
    world: str | Path | World | None = None, *, map_text: str | None = None, **world_kwargs: Any
) -> World:
    """The one world factory: the world of a ``world=`` / ``map_text=`` / ``**world_kwargs`` call.

    ``world`` is what :func:`load_world` takes (a built-in name, a map file's path, map text or
    a :class:`World`; default ``"trap"``), ``map_text`` map text instead of it, and
    ``world_kwargs`` the world's :data:`WORLD_ARGUMENTS` (``rewards`` may be a dict). Every
    environment and trainer builds its world here; ``ValueError`` for arguments that do not fit.
    """
    if world is not None and map_text is not None:
        raise ValueError("give either world or map_text, not both")
    unknown = sorted(set(world_kwargs) - set(WORLD_ARGUMENTS))
    if unknown:
        hint = ""
        if "autoreset_mode" in unknown:
            hint = (
                " (autoreset_mode is an argument of the vector env: "
                "gymnasium.make_vec(..., vectorization_mode='vector_entry_point', "
                "autoreset_mode=...), or vector_kwargs={'autoreset_mode': ...} for 'sync')"
            )
        raise ValueError(
            f"unknown argument(s) {unknown}; the world takes {list(WORLD_ARGUMENTS)}{hint}"
        )
    kwargs = dict(world_kwargs)
    rewards = kwargs.get("rewards")
    if isinstance(rewards, Mapping):
        kwargs["rewards"] = Rewards.from_dict(rewards)
    if isinstance(world, World):
        if kwargs:
            raise ValueError(
                f"world is already a World; cannot also apply {sorted(kwargs)} to it "
                f"(build the World with them instead)"
            )
        return world
    source = map_text if map_text is not None else ("trap" if world is None else world)
    return load_world(source, **kwargs)
