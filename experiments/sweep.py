"""Run a sweep: seeds x float hyperparameters vmapped per group, groups = structural settings.

    python -m experiments.sweep SPEC.json --out DIR [--resume]
    python -m experiments.sweep --models vin,gppn --ks 10,20 --fs vin=5 --fs gppn=9 \
        --seeds 3 --lrs 1e-3,5e-3 --epochs 30 --set base.planner.remat=1 --out DIR

SPEC.json is a :class:`jgppn.sweeps.sweep_spec.SweepSpec` file (its module doc shows the
format; flat
files of format 1, from before, are read too). Flags override its settings. Grid flags take comma
lists; ``--ks/--fs/--l-hs/--l-qs`` may be repeated as ``MODEL=v1,v2`` for per-model values.
``--seeds N`` means seeds 0..N-1, ``--seeds 3,7,9`` an explicit list. ``--set KEY=VALUE``
(repeatable) sets any setting by its place in the spec (``base.planner.impl=conv``,
``grid.l_h=[32,64]``, ``data.seed=3``); VALUE is JSON, or else a string. Writes
``DIR/results.jsonl`` (a row per run), ``DIR/summary.md`` and ``DIR/summary.json`` (mean ± std
over seeds per configuration); see :mod:`jgppn.sweeps.sweep` for the other files. A bad spec is
refused before anything is compiled.

Multi-host: start the same command on every host with ``--coordinator HOST:PORT
--num-processes N --process-id I`` (JAX's own distributed runtime); process 0 writes.
"""

from __future__ import annotations

import argparse
import json
import sys

# Flags of the grid and of common settings; each sets the flat spec key of its name (the
# grid axis named without the "s", see jgppn.sweeps.sweep_spec.FLAT_KEYS). --set reaches the rest.
GRID_FLAGS = {  # flag dest -> (flat spec key, element type)
    "models": ("models", str), "mechanisms": ("mechanisms", str), "sizes": ("sizes", int),
    "ks": ("ks", int), "fs": ("fs", int), "l_hs": ("l_hs", int), "l_qs": ("l_qs", int),
    "lrs": ("learning_rates", float), "max_grad_norms": ("max_grad_norms", float),
    "rmsprop_decays": ("rmsprop_decays", float), "rmsprop_eps": ("rmsprop_eps", float),
}
SCALAR_FLAGS = {"name": str, "epochs": int, "batch_size": int, "optimizer": str,
                "eval_batch_size": int, "gppn_gate": str, "dtype": str, "unroll": int,
                "micro_batch": int, "data": str, "train_size": int, "valid_size": int,
                "test_size": int, "data_seed": int, "data_dir": str}


class FlagError(ValueError):
    pass


def _parse_values(text: str, kind, flag: str) -> list:
    try:
        return [kind(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise FlagError(f"--{flag}: cannot read {text!r} as a list of {kind.__name__}") from None


def parse_grid(texts: list[str], kind, flag: str):
    """``["3,5"]`` -> [3, 5]; ``["vin=5", "gppn=9,11"]`` -> {"vin": [5], "gppn": [9, 11]}."""
    if not any("=" in t for t in texts):
        return [v for t in texts for v in _parse_values(t, kind, flag)]
    out = {}
    for text in texts:
        if "=" not in text:
            raise FlagError(f"--{flag}: mix of per-model (MODEL=...) and plain values {texts}")
        model, values = text.split("=", 1)
        out[model.strip().lower()] = _parse_values(values, kind, flag)
    return out


def parse_seeds(text: str):
    values = _parse_values(text, int, "seeds")
    return values[0] if len(values) == 1 and "," not in text else values


def add_spec_flags(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("grid (comma lists; override SPEC keys)")
    for dest in GRID_FLAGS:
        flag = "--" + dest.replace("_", "-")
        per_model = dest in ("ks", "fs", "l_hs", "l_qs")
        group.add_argument(flag, dest=dest, action="append" if per_model else None,
                           help="repeatable as MODEL=v1,v2" if per_model else None)
    group.add_argument("--seeds", help="a count N (seeds 0..N-1) or a list 0,4,7")
    group = parser.add_argument_group("static settings (override SPEC keys)")
    for dest, kind in SCALAR_FLAGS.items():
        group.add_argument("--" + dest.replace("_", "-"), dest=dest, type=kind)
    group.add_argument("--mask-walls", action="store_true", default=None)
    group.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="any setting by its place in the spec, e.g. base.planner.remat=1 "
                            "or grid.l_h=[32,64] (VALUE: JSON, else a string); repeatable")


def parse_set(text: str) -> dict:
    """``"base.planner.remat=1"`` -> ``{"base": {"planner": {"remat": 1}}}``: the value as
    JSON, or else as a string."""
    key, sep, value = text.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise FlagError(f"--set: expected KEY=VALUE (e.g. base.planner.remat=1), got {text!r}")
    try:
        value = json.loads(value)
    except json.JSONDecodeError:
        pass
    for part in reversed(parts):
        value = {part: value}
    return value


def _merge(into: dict, changes: dict) -> dict:
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value
    return into


def spec_changes_from_args(args) -> dict:
    """Every flag given, as keywords of :meth:`SweepSpec.replace` (flat keys, and the nested
    parts that ``--set`` names)."""
    changes = {}
    for dest, (key, kind) in GRID_FLAGS.items():
        value = getattr(args, dest)
        if value is not None:
            texts = value if isinstance(value, list) else [value]
            changes[key] = parse_grid(texts, kind, dest.replace("_", "-"))
    if args.seeds is not None:
        changes["seeds"] = parse_seeds(args.seeds)
    for dest in SCALAR_FLAGS:
        if getattr(args, dest) is not None:
            changes[dest] = getattr(args, dest)
    if args.mask_walls:
        changes["mask_walls"] = True
    for text in args.set or ():
        _merge(changes, parse_set(text))
    return changes


def spec_from_args(args, changes: dict):
    """The SweepSpec: SPEC's (or the defaults), then ``changes``; every check done."""
    from jgppn.sweeps.sweep_spec import SweepSpec

    spec = SweepSpec.from_file(args.spec) if args.spec else SweepSpec()
    return spec.replace(**changes) if changes else spec


def add_run_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="sweep directory")
    parser.add_argument("--resume", action="store_true", help="continue a killed sweep")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--chunk", default="auto",
                        help="runs evaluated at once per device: auto (CPU 1, else all), "
                             "all, or an integer")
    group = parser.add_argument_group("multi-host (jax.distributed)")
    group.add_argument("--coordinator", help="HOST:PORT of process 0")
    group.add_argument("--num-processes", type=int)
    group.add_argument("--process-id", type=int)


def init_distributed(args) -> None:
    """jax.distributed.initialize from the flags (before anything else touches JAX)."""
    if args.coordinator is None:
        return
    if args.num_processes is None or args.process_id is None:
        raise FlagError("--coordinator needs --num-processes and --process-id")
    import jax

    try:  # CPU processes need a collectives backend to gather results
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, ValueError):
        pass
    jax.distributed.initialize(coordinator_address=args.coordinator,
                               num_processes=args.num_processes, process_id=args.process_id)


def parse_chunk(text: str):
    if text in ("auto", "all"):
        return text
    try:
        return int(text)
    except ValueError:
        raise FlagError(f"--chunk: expected auto, all or an integer, got {text!r}") from None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.sweep",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("spec", nargs="?", help="sweep spec JSON file (optional)")
    add_spec_flags(parser)
    add_run_flags(parser)
    args = parser.parse_args(argv)
    try:
        changes = spec_changes_from_args(args)
        chunk = parse_chunk(args.chunk)
        init_distributed(args)  # jgppn's imports initialise the JAX backend: do this first
        from jgppn.sweeps.sweep import run_sweep

        spec = spec_from_args(args, changes)  # every check, before any compilation
        result = run_sweep(spec, args.out, resume=args.resume, chunk=chunk,
                           progress=not args.quiet)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import jax

    from jgppn.sweeps.sweep import summary_markdown

    if jax.process_index() != 0:  # process 0 reports for all
        return 0
    print(summary_markdown(result.summary, f"Sweep {spec.name}"))
    print(f"{len(result.rows)} runs in {len(result.groups_run) + len(result.groups_skipped)} "
          f"groups ({len(result.groups_skipped)} read back); results in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
