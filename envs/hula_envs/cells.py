"""Cell kinds, their map characters and window codes, and the four moves."""

from __future__ import annotations

FREE, OBSTACLE, TRAP, GOAL = 0, 1, 2, 3
"""Cell kinds as stored in a world's grid (``S`` start cells are ``FREE``)."""

CHARS = {".": FREE, "S": FREE, "#": OBSTACLE, "T": TRAP, "G": GOAL}
"""Map characters and the cell kind each one stands for."""

KIND_CHARS = {FREE: ".", OBSTACLE: "#", TRAP: "T", GOAL: "G"}

WINDOW_CODES = {FREE: 0.0, OBSTACLE: -1.0, TRAP: -2.0, GOAL: 1.0}
"""Codes of the partially observable window (reference section 2); traps get a code of their own."""

OUTSIDE_CODE = -5.0
"""Window code of cells beyond the map's edge."""

ACTION_NAMES = ("up", "down", "left", "right")
CALL_ACTION = 4
"""The action after the four moves that calls the expert (the robot's "ask")."""
DELTAS = ((-1, 0), (1, 0), (0, -1), (0, 1))
"""(row, col) change of each move, in action order."""
