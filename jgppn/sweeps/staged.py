"""Studies trained in stages: one-group sweeps stopped after a given epoch, or when a time
budget runs out, and continued by the next call.

A study (the SymPlan table, the long-horizon depths) is a list of cells, each one
:func:`jgppn.sweeps.sweep.run_sweep` over its seeds in ``OUT/<cell>/``. To advance every cell
a little on a small machine, :func:`train_cells` trains each cell up to ``until_epoch`` and
stops it there through the sweep's ``on_epoch`` hook; the sweep has checkpointed the epoch, so
the next call with a larger ``until_epoch`` resumes it bit for bit. A cell counts its epochs
from its ``history.jsonl`` and is finished once its ``result.json`` exists.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable

from jgppn.io.fileio import read_jsonl
from jgppn.sweeps.sweep import run_sweep
from jgppn.sweeps.sweep_spec import SweepSpec


class _Pause(Exception):
    """Raised from the epoch hook to stop a cell at its budget (it resumes)."""


def group_dir(out_dir: str, spec: SweepSpec) -> str:
    """The run folder of a one-group sweep written to ``out_dir``."""
    return os.path.join(out_dir, "groups", spec.groups()[0].name)


def epochs_done(gdir: str) -> int:
    """The epochs a group has trained (0 before its first)."""
    history = os.path.join(gdir, "history.jsonl")
    return len(read_jsonl(history)) if os.path.exists(history) else 0


def finished(gdir: str) -> bool:
    """Whether a group has trained all its epochs and written its test results."""
    return os.path.exists(os.path.join(gdir, "result.json"))


def epochs_label(done: int, of: int, finished: bool = False) -> str:
    """``"30"`` for a cell that has run all its epochs (or ended early, ``finished``),
    ``"5 of 30 epochs"`` before."""
    return f"{done}" if finished or done >= of else f"{done} of {of} epochs"


def train_cells(cells: Iterable[tuple[SweepSpec, str]], epochs: int,
                until_epoch: int | None = None, stop: Callable[[], bool] | None = None,
                chunk="auto", progress: bool = True) -> None:
    """Train (or continue) each ``(spec, out_dir)`` cell in order, every one up to
    ``until_epoch`` (None: to its last of ``epochs``). ``stop()``, if given, is asked after
    every epoch and before each cell: True pauses the study there (a time budget). A cell
    already finished, or already at ``until_epoch``, is passed over."""
    def pause(group, epoch, row):
        if epoch < epochs and ((until_epoch is not None and epoch >= until_epoch)
                               or (stop is not None and stop())):
            raise _Pause

    for spec, out in cells:
        gdir = group_dir(out, spec)
        done = epochs_done(gdir)
        if finished(gdir) or (until_epoch is not None and until_epoch <= done < epochs):
            continue
        if stop is not None and stop():
            return
        try:
            run_sweep(spec, out, resume=os.path.exists(os.path.join(out, "spec.json")),
                      chunk=chunk, progress=progress, on_epoch=pause)
        except _Pause:
            pass
