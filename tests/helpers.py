"""Pieces several test files share: stopping a run mid-way, the planner flags' errors, and
the XLA flags a subprocess inherits."""

from __future__ import annotations

import os


class Killed(Exception):
    """Raised from an ``on_epoch`` hook to stop a run or sweep, as a kill would."""


def kill_after(epoch: int = 1):
    """An ``on_epoch`` hook that raises :class:`Killed` once epoch ``epoch`` is written: for a
    run (``on_epoch(epoch, row)``) or a sweep (``on_epoch(group, epoch, row)``)."""

    def on_epoch(*args):
        if args[-2] == epoch:
            raise Killed

    return on_epoch


# Bad planner flags and the error each gets, the same from every command whose planner flags
# jgppn.cli.cli generates.
PLANNER_FLAG_ERRORS = [
    (["--k", "0"], "k must be an integer >= 1, got 0"),
    (["--f", "4"], "f must be odd"),
]


def xla_flags_without(prefix: str, *extra: str) -> str:
    """This process's ``XLA_FLAGS`` less every flag that starts with ``prefix``, then
    ``extra``: a subprocess keeps the suite's other flags (tests/conftest.py)."""
    kept = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(prefix)]
    return " ".join([*kept, *extra])
