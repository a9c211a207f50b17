"""Transition kernels ("mechanisms") of the 2D maze worlds, as static data.

A state is ``(orientation, y, x)``; every action costs 1. Each mechanism lists, for every
action and orientation, the move ``(dy, dx, next_orientation)``. A move whose target cell is a
wall (or off the grid) is blocked and the agent stays in place.

Action and orientation orders are the original implementation's, so that labels and
datasets interoperate:

- NEWS: actions [N, E, W, S], one orientation.
- Moore: actions [N, E, W, S, NE, NW, SE, SW], one orientation; diagonals cost 1 and need only
  their target cell free (corner cutting allowed).
- Differential drive: orientations [N, E, W, S]; actions [forward, turn right, turn left].

The original's differential-drive "forward" checks the *current* cell, so driving into a wall
enters a dead wall state; jgppn keeps the agent in place instead (it changes no optimal
distance and no metric).
"""

from __future__ import annotations

from dataclasses import dataclass

# Heading of each compass orientation, (dy, dx), y growing downwards (row index).
_HEADINGS = {"N": (-1, 0), "E": (0, 1), "W": (0, -1), "S": (1, 0)}
_DIAGONALS = {"NE": (-1, 1), "NW": (-1, -1), "SE": (1, 1), "SW": (1, -1)}


@dataclass(frozen=True)
class Mechanism:
    """A transition kernel: ``moves[a][o] = (dy, dx, next_orientation)``."""

    name: str
    action_names: tuple[str, ...]
    orientation_names: tuple[str, ...]
    moves: tuple[tuple[tuple[int, int, int], ...], ...]

    @property
    def num_actions(self) -> int:
        """A, the number of actions."""
        return len(self.action_names)

    @property
    def num_orientations(self) -> int:
        """O, the number of orientations (goal-map channels)."""
        return len(self.orientation_names)

    def __post_init__(self):
        if len(self.moves) != self.num_actions:
            raise ValueError(f"{self.name}: {len(self.moves)} move rows for "
                             f"{self.num_actions} actions")
        for row in self.moves:
            if len(row) != self.num_orientations:
                raise ValueError(f"{self.name}: a move row has {len(row)} entries for "
                                 f"{self.num_orientations} orientations")


def _translations(names_and_steps: dict[str, tuple[int, int]]) -> Mechanism:
    names = tuple(names_and_steps)
    moves = tuple(((dy, dx, 0),) for dy, dx in names_and_steps.values())
    kind = "news" if len(names) == 4 else "moore"
    return Mechanism(kind, names, ("any",), moves)


NEWS = _translations(_HEADINGS)
MOORE = _translations({**_HEADINGS, **_DIAGONALS})

_ORIENTATIONS = ("N", "E", "W", "S")
_TURN_RIGHT = (1, 3, 0, 2)  # N->E, E->S, W->N, S->W
_TURN_LEFT = (2, 0, 3, 1)  # N->W, E->N, W->S, S->E
DIFFDRIVE = Mechanism(
    "diffdrive",
    ("forward", "turn_right", "turn_left"),
    _ORIENTATIONS,
    (
        tuple((*_HEADINGS[o], i) for i, o in enumerate(_ORIENTATIONS)),
        tuple((0, 0, _TURN_RIGHT[i]) for i in range(4)),
        tuple((0, 0, _TURN_LEFT[i]) for i in range(4)),
    ),
)

MECHANISMS = {"news": NEWS, "moore": MOORE, "diffdrive": DIFFDRIVE}
_ALIASES = {"differential_drive": "diffdrive", "differential-drive": "diffdrive",
            "diff_drive": "diffdrive"}


def get_mechanism(name: str | Mechanism) -> Mechanism:
    """The mechanism called ``name`` ("news" | "moore" | "diffdrive"), case-insensitive."""
    if isinstance(name, Mechanism):
        return name
    if not isinstance(name, str):
        raise TypeError(f"mechanism must be a name or a Mechanism, got {name!r}")
    key = _ALIASES.get(name.lower(), name.lower())
    if key not in MECHANISMS:
        raise ValueError(f"unknown mechanism {name!r}; expected one of "
                         f"{', '.join(repr(k) for k in MECHANISMS)}")
    return MECHANISMS[key]


def mechanism_for_shape(num_actions: int, num_orientations: int) -> Mechanism:
    """The mechanism whose (A, O) is the given pair, e.g. from a dataset's label shape."""
    for mech in MECHANISMS.values():
        if (mech.num_actions, mech.num_orientations) == (num_actions, num_orientations):
            return mech
    raise ValueError(f"no mechanism has {num_actions} actions and {num_orientations} "
                     "orientations (news is 4x1, moore 8x1, diffdrive 3x4)")
