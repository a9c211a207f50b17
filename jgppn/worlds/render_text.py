"""Plain-text pictures of mazes and policies, for terminals and logs."""

from __future__ import annotations

import numpy as np

from jgppn.worlds.mechanisms import Mechanism, get_mechanism

_ARROWS = {"N": "^", "E": ">", "W": "<", "S": "v", "NE": "/", "NW": "\\", "SE": "\\",
           "SW": "/", "forward": "F", "turn_right": "R", "turn_left": "L"}


def format_maze(maze, goal=None, actions=None, mechanism: str | Mechanism = "news",
                orientation: int = 0) -> str:
    """A maze [S, S] as text: ``#`` wall, ``.`` free, ``G`` goal cell.

    ``goal`` is ``(o, y, x)`` or a goal map [O, S, S]; ``actions`` int [O, S, S] draws the
    policy of orientation ``orientation`` on free cells (NEWS/Moore arrows, F/R/L for
    differential drive).
    """
    maze = np.asarray(maze)
    mech = get_mechanism(mechanism)
    if goal is not None:
        goal = np.asarray(goal)
        if goal.ndim == 3:
            goal = np.argwhere(goal > 0)[0]
    lines = []
    for y in range(maze.shape[0]):
        row = []
        for x in range(maze.shape[1]):
            if goal is not None and (y, x) == (int(goal[1]), int(goal[2])):
                row.append("G")
            elif maze[y, x] == 0:
                row.append("#")
            elif actions is not None:
                name = mech.action_names[int(np.asarray(actions)[orientation, y, x])]
                row.append(_ARROWS.get(name, "?"))
            else:
                row.append(".")
        lines.append(" ".join(row))
    return "\n".join(lines)
