"""The command line shared by the staged studies (``symplan``, ``long_horizon``): a preset,
a maze size, ``--until-epoch`` to advance every cell to an epoch budget, and the table."""

from __future__ import annotations

import argparse
import sys
import time


def study_parser(prog: str, description: str, presets) -> argparse.ArgumentParser:
    """The arguments every staged study takes; a study adds its own before parsing."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--preset", default="cpu", choices=sorted(presets))
    parser.add_argument("--size", type=int, help="maze size (default: the preset's first)")
    parser.add_argument("--until-epoch", type=int, help="stop every cell after this epoch")
    parser.add_argument("--out", default="results_cpu")
    parser.add_argument("--data-dir", default="data")
    parser.add_argument("--chunk", default="auto", help="runs at once per device")
    parser.add_argument("--budget-minutes", type=float,
                        help="pause the study at the first epoch end (or before the next "
                             "cell) after this many minutes; a rerun continues from there")
    parser.add_argument("--table-only", action="store_true", help="only write the table")
    parser.add_argument("--quiet", action="store_true")
    return parser


def parse_study(parser: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """Parse, name a bad ``--until-epoch``, ``--chunk`` or ``--budget-minutes`` in the
    parser's error, turn ``--chunk`` into what :func:`jgppn.sweeps.sweep.run_sweep` takes,
    and set ``args.stop``: None, or the time budget's ``stop()`` for
    :func:`jgppn.sweeps.staged.train_cells`, its clock started now."""
    args = parser.parse_args(argv)
    if args.until_epoch is not None and args.until_epoch < 1:
        parser.error(f"--until-epoch {args.until_epoch}: give an epoch >= 1")
    args.stop = None
    if args.budget_minutes is not None:
        if not args.budget_minutes > 0:  # also refuses nan
            parser.error(f"--budget-minutes {args.budget_minutes}: give a number of minutes > 0")
        deadline = time.monotonic() + 60 * args.budget_minutes
        args.stop = lambda: time.monotonic() >= deadline
    if args.chunk not in ("auto", "all"):
        try:
            args.chunk = int(args.chunk)
        except ValueError:
            parser.error(f"--chunk {args.chunk}: give 'auto', 'all' or a whole number")
    return args


def train_stage(train, args: argparse.Namespace) -> int:
    """Run ``train()`` unless ``--table-only``; 0, or 2 with the one-line message of a
    ValueError (a bad setting found once the study's specs are built)."""
    if args.table_only:
        return 0
    try:
        train()
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
