"""The built-in maps of the HULA paper, exactly as the authors drew them.

Legend: ``.`` free, ``#`` obstacle, ``T`` trap, ``G`` goal, ``S`` a start cell.
Row 0 is the top row; a cell is ``(row, col)``.
"""

from __future__ import annotations

from dataclasses import dataclass

TRAP_MAP = """\
..........
......###.
..TT....#.
..TT......
..........
....TTT...
..#.TTT...
..#.......
.###......
.........G
"""

SHORTCUT_MAP = """\
..........
.......#..
......###.
..........
..........
..TT.TT...
..TT.TT...
..TT.TT...
..........
....G.....
"""

PARTIAL_MAP = """\
...###.....#####
...###.....#####
...###.....#####
....#...........
...........#####
...........#####
...........###.#
....#..........G
...###.....#####
...###.....#####
...###.....#####
"""


@dataclass(frozen=True)
class BuiltinWorld:
    """How to build one of the paper's worlds; what it leaves out is a :class:`World`'s
    default (the 10x10 worlds')."""

    name: str
    description: str
    map_text: str
    slip: float = 0.45
    goal_reward: float = 98.0
    observation: str = "position"
    max_episode_steps: int = 200
    """The authors' episode limit."""
    start_rows: tuple[int, ...] | None = None
    """Rows whose free cells are the start set; ``None``: every free cell."""


BUILTIN_WORLDS: dict[str, BuiltinWorld] = {
    "trap": BuiltinWorld(
        name="trap",
        description="10x10, slippery; the agent must go around two blocks of traps",
        map_text=TRAP_MAP,
    ),
    "shortcut": BuiltinWorld(
        name="shortcut",
        description="10x10, slippery; a narrow alley between traps is the short way to the goal",
        map_text=SHORTCUT_MAP,
        start_rows=(0, 1, 2),
    ),
    "partial": BuiltinWorld(
        name="partial",
        description="11x16, deterministic; a 5x5 window cannot tell corridor row 3 from row 7",
        map_text=PARTIAL_MAP,
        slip=0.0,
        goal_reward=198.0,
        observation="window",
        max_episode_steps=25,
    ),
}
