"""The ``jgppn`` command (also ``python -m jgppn``): what an installed user runs.

    jgppn data build --mechanism news --size 15 --out data/news15.npz
    jgppn train --model gppn --mechanism news --k 20 --f 9 --data PATH --out RUN_DIR
    jgppn evaluate RUN_DIR [--data PATH]
    jgppn sweep SPEC.json --out DIR [--resume]

Each subcommand is a pair of functions, ``configure_<name>(parser)`` (its flags) and
``run_<name>(args)`` (its work; an exit status), so that a script such as
``experiments/train.py`` in a checkout can offer the same command under its own name with
:func:`command_main`. ``data`` is :func:`jgppn.worlds.data.main` (``build`` / ``info`` /
``convert``). The paper's tables (``python -m experiments.run_all`` and friends) need the
source checkout; this command does not.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

DESCRIPTION = "Gated Path Planning Networks in JAX: datasets, training, evaluation, sweeps."


# ----------------------------------------------------------------------------- train

def configure_train(parser: argparse.ArgumentParser) -> None:
    """Every planner, training and data flag (:mod:`jgppn.cli.cli`), seed, run directory."""
    from jgppn.cli.cli import add_data_flags, add_training_flags

    add_training_flags(parser)
    add_data_flags(parser)
    parser.add_argument("--seed", type=int, default=0, help="initialisation/shuffling seed")
    parser.add_argument("--out", required=True, help="run directory")
    parser.add_argument("--resume", action="store_true", help="continue a killed run")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run_train(args: argparse.Namespace) -> int:
    """Train one planner into ``--out`` (:func:`jgppn.train.run.fit`); prints its summary."""
    from jgppn.cli.cli import configs_from_args, dataset_from_args
    from jgppn.train.run import fit

    try:
        config, hparams = configs_from_args(args)
        dataset, path = dataset_from_args(args, config.planner.mechanism, not args.quiet)
        summary = fit(config, dataset, args.seed, args.out, hparams, resume=args.resume,
                      progress=not args.quiet, data_path=path)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


# ----------------------------------------------------------------------------- evaluate

_PLANNER_FLAGS = ("model", "mechanism", "k", "f", "l_h", "l_q", "torch_key")


def configure_evaluate(parser: argparse.ArgumentParser) -> None:
    """A run directory, or ``--torch-checkpoint`` with its planner sizes, or
    ``--pretrained``; the dataset and splits to evaluate on."""
    from jgppn.weights.torch_checkpoint import CHECKPOINT_KEYS

    parser.add_argument("run_dir", nargs="?", help="a run directory written by train")
    parser.add_argument("--data", help="dataset file (default: the run's own)")
    parser.add_argument("--splits", default="train,valid,test")
    parser.add_argument("--by-distance", nargs="?", const="default", metavar="EDGES",
                        help="also %%Opt per band of distance to the goal, and for VIN / "
                             "Hyper-VIN the rank correlation of the value map with -distance "
                             "(jgppn.analysis.diagnostics); EDGES: increasing band starts, e.g. "
                             "1,5,10,15,20,30 (the default)")
    torch_args = parser.add_argument_group(
        "a model trained with the authors' PyTorch code (instead of RUN_DIR)")
    torch_args.add_argument("--torch-checkpoint", metavar="FILE",
                            help="their .pth, or its state_dict's arrays as .npz")
    torch_args.add_argument("--model", choices=("vin", "gppn"))
    torch_args.add_argument("--mechanism")
    torch_args.add_argument("--k", type=int)
    torch_args.add_argument("--f", type=int)
    torch_args.add_argument("--l-h", type=int, help="default 150")
    torch_args.add_argument("--l-q", type=int, help="VIN only; default 600")
    torch_args.add_argument("--torch-key", choices=CHECKPOINT_KEYS,
                            help="the .pth entry to read (default best_model)")
    pre = parser.add_argument_group("a shipped pretrained planner (instead of RUN_DIR)")
    pre.add_argument("--pretrained", metavar="NAME",
                     help="one of jgppn.pretrained_names(); with --data, or fresh test mazes "
                          "of --size (default its own) for --mechanism")
    pre.add_argument("--size", type=int, help="maze size of the fresh test mazes")
    pre.add_argument("--mazes", type=int, default=1000, help="fresh test mazes (default 1000)")


def _torch_planner(args: argparse.Namespace):
    """The PlannerConfig of the --torch-checkpoint flags (ValueError naming a missing one)."""
    from jgppn.models import PlannerConfig

    for name in ("model", "mechanism", "k", "f", "data"):
        if getattr(args, name) is None:
            raise ValueError(f"--torch-checkpoint needs --{name}")
    sizes = {name: getattr(args, name) for name in ("l_h", "l_q")
             if getattr(args, name) is not None}
    return PlannerConfig(model=args.model, mechanism=args.mechanism, k=args.k, f=args.f,
                         **sizes)


def _band_edges(text: str | None) -> tuple[int, ...] | None:
    """The ``--by-distance`` edges (None without the flag; ValueError naming a bad list)."""
    from jgppn.analysis.diagnostics import DEFAULT_EDGES, check_edges
    from jgppn.cli.flags import int_list

    if text is None:
        return None
    if text == "default":
        return DEFAULT_EDGES
    edges = int_list("--by-distance", text)
    try:
        return check_edges(edges)
    except ValueError as err:
        raise ValueError(f"--by-distance {text!r}: {err}") from None


def _evaluate(args: argparse.Namespace, splits: tuple[str, ...]) -> dict:
    """The results of whichever source the flags name (ValueError for a bad mix)."""
    from jgppn.analysis import evaluate

    edges = _band_edges(args.by_distance)
    if args.pretrained is not None:
        if args.run_dir is not None or args.torch_checkpoint is not None:
            raise ValueError("--pretrained goes alone: no run directory or --torch-checkpoint")
        if args.mazes < 1:
            raise ValueError(f"--mazes must be >= 1, got {args.mazes}")
        return evaluate.evaluate_pretrained(args.pretrained, args.data, splits, args.mechanism,
                                            args.size, args.mazes, edges=edges)
    if args.size is not None:
        raise ValueError("--size goes with --pretrained")
    if args.torch_checkpoint is None:
        given = [n for n in _PLANNER_FLAGS if getattr(args, n) is not None]
        if given:
            raise ValueError(f"--{given[0].replace('_', '-')} goes with --torch-checkpoint")
        if args.run_dir is None:
            raise ValueError("pass a run directory or --torch-checkpoint FILE")
        return evaluate.evaluate_run(args.run_dir, args.data, splits, edges)
    if args.run_dir is not None:
        raise ValueError("pass a run directory or --torch-checkpoint, not both")
    return evaluate.evaluate_torch_checkpoint(args.torch_checkpoint, _torch_planner(args),
                                              args.data, splits, args.torch_key or "best_model",
                                              edges)


def run_evaluate(args: argparse.Namespace) -> int:
    """Print a line per split (:func:`jgppn.analysis.evaluate.split_line`), then the results
    as JSON."""
    from jgppn.analysis.diagnostics import diagnosis_lines
    from jgppn.analysis.evaluate import split_line

    splits = tuple(args.splits.split(","))
    try:
        results = _evaluate(args, splits)
    except (ValueError, ModuleNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for name in dict.fromkeys(splits + ("test",)):
        if name in results:
            print(split_line(name, results[name]))
            if "by_distance" in results[name]:
                for line in diagnosis_lines(results[name]["by_distance"]):
                    print("       " + line)
    print(json.dumps(results))
    return 0


# ----------------------------------------------------------------------------- sweep

def configure_sweep(parser: argparse.ArgumentParser) -> None:
    """A sweep spec file (:class:`jgppn.sweeps.sweep_spec.SweepSpec` as JSON) and where to run
    it."""
    parser.add_argument("spec", help="sweep spec JSON file (the keys of jgppn.SweepSpec)")
    parser.add_argument("--out", required=True, help="sweep directory")
    parser.add_argument("--resume", action="store_true",
                        help="continue a sweep of the same spec in --out")
    parser.add_argument("--chunk", default="auto",
                        help="runs at once per device: auto, all or an integer >= 1")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _chunk(text: str):
    """``auto``, ``all`` or a positive int, from the --chunk flag (ValueError otherwise)."""
    if text in ("auto", "all"):
        return text
    if text.isdigit() and int(text) >= 1:
        return int(text)
    raise ValueError(f"--chunk: expected auto, all or an integer >= 1, got {text!r}")


def run_sweep(args: argparse.Namespace) -> int:
    """Run the spec into ``--out`` (:func:`jgppn.sweeps.sweep.run_sweep`); print its summary."""
    from jgppn.sweeps import sweep
    from jgppn.sweeps.sweep_spec import SweepSpec

    try:
        chunk = _chunk(args.chunk)
        spec = SweepSpec.from_file(args.spec)  # every check, before any compilation
        result = sweep.run_sweep(spec, args.out, resume=args.resume, chunk=chunk,
                                 progress=not args.quiet)
    except ValueError as err:  # SweepSpecError, SweepError, DatasetError
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(sweep.summary_markdown(result.summary, f"Sweep {spec.name}"))
    print(f"{len(result.rows)} runs in {len(result.groups_run) + len(result.groups_skipped)} "
          f"groups ({len(result.groups_skipped)} read back); results in {args.out}")
    return 0


# ----------------------------------------------------------------------------- the command

# name -> (help, configure, run); "data" is forwarded to jgppn.worlds.data.main as it stands.
COMMANDS: dict[str, tuple[str, Callable | None, Callable | None]] = {
    "data": ("build, inspect or convert a maze dataset (build / info / convert)", None, None),
    "train": ("train one planner: history, checkpoints each epoch, summary.json",
              configure_train, run_train),
    "evaluate": ("evaluate a run, an authors' PyTorch checkpoint or a pretrained planner",
                 configure_evaluate, run_evaluate),
    "sweep": ("run a sweep spec (seeds x hyperparameters vmapped per group)",
              configure_sweep, run_sweep),
}


def command_main(name: str, argv: list[str] | None = None, prog: str | None = None) -> int:
    """One subcommand as a program of its own (``prog``: the name its usage line shows)."""
    help_text, configure, run = COMMANDS[name]
    if configure is None:
        from jgppn.worlds.data import main as data_main

        return data_main(argv)
    parser = argparse.ArgumentParser(prog=prog or f"jgppn {name}",
                                     description=help_text[0].upper() + help_text[1:])
    configure(parser)
    return run(parser.parse_args(argv))


def build_parser() -> argparse.ArgumentParser:
    """The ``jgppn`` parser, a subparser per entry of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(prog="jgppn", description=DESCRIPTION)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_text, configure, _) in COMMANDS.items():
        description = help_text[0].upper() + help_text[1:]
        if configure is None:  # listed only: main hands its arguments to jgppn.worlds.data.main
            commands.add_parser(name, help=help_text, add_help=False)
        else:
            configure(commands.add_parser(name, help=help_text, description=description))
    return parser


def main(argv: list[str] | None = None) -> int:
    """``jgppn COMMAND ...``: the exit status of the subcommand."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    if argv[:1] == ["data"]:  # jgppn.worlds.data's own parser reads the rest, --help included
        return command_main("data", argv[1:])
    args = parser.parse_args(argv)
    return COMMANDS[args.command][2](args)
