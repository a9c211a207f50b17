"""Every table and figure of the paper, most important first, then the report.

    python -m experiments.run_all --preset smoke|cpu|paper [--out results] [--only a,b]
        [--skip a,b] [--seeds-beyond N] [--force]

Order: Table 2 (K x F; its runs also give Tables 1, 3 and Figures 2, 3), Table 3, Table 1,
Table 5 (seed variance), Table 6 (learning speed), Table 7 (maze size), Table 4 (dataset
size), Figure 2, Figure 3, Table 9 (learning rates), Table 10 (Hyper-VIN, value iteration),
size generalisation, the 3D ViZDoom table (``experiments.paper.doom3d``: its rendered datasets
under ``--data-dir``/doom3d), and with ``--seeds-beyond N`` (default 32 on an accelerator, 0 on CPU)
Table 5 again with N seeds. Every table resumes: rerun the same command after an
interruption and finished cells are skipped. A table that fails is reported and the others
go on; the exit status is 1 if any failed.

Fitting the accelerator: it looks at ``jax.devices()``. On GPU/TPU every group's runs (seeds,
learning rates) are vmapped at once (``--chunk all``) and the run axis is spread over all
devices; with less than 40 GiB per device, groups are run 4 runs at a time. On CPU runs go
one at a time, and ``--preset paper`` is refused without ``--force`` (weeks of CPU time).
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from collections.abc import Callable
from functools import partial

from experiments import report
from experiments.paper import variance
from experiments.paper.tables import DOOM, NAMES, STEPS
from jgppn.analysis import reproduce as rp


def device_plan(devices) -> dict:
    """``{"platform", "count", "memory_gib", "chunk"}`` for the devices found (pure)."""
    first = devices[0]
    memory = None
    try:
        stats = first.memory_stats() or {}
        memory = stats.get("bytes_limit", 0) / 2**30 or None
    except (AttributeError, RuntimeError, NotImplementedError):
        pass
    if first.platform == "cpu":
        chunk = "auto"
    else:
        chunk = "all" if memory is None or memory >= 40 else "4"
    return {"platform": first.platform, "count": len(devices), "memory_gib": memory,
            "chunk": chunk}


def _names(text: str | None, flag: str) -> list[str]:
    names = [n.strip() for n in (text or "").split(",") if n.strip()]
    unknown = [n for n in names if n not in NAMES]
    if unknown:
        raise rp.ReproduceError(f"{flag}: unknown table(s) {unknown}; known: {', '.join(NAMES)}")
    return names


def run_table(module: str, preset: str, out: str, data_dir: str, chunk, progress: bool) -> int:
    """One 2D table as ``python -m experiments.paper.<module>`` runs it (its table printed); an
    exit status (2: bad input)."""
    experiment = importlib.import_module(f"experiments.paper.{module}").EXPERIMENT
    return rp.run_and_show(experiment, preset, out, data_dir, progress=progress, chunk=chunk)


def run_doom(preset: str, out: str, data_dir: str, progress: bool) -> int:
    """The 3D table (:func:`experiments.paper.doom3d.run`): its run directories under
    ``OUT/3d-results``, its rendered datasets under ``DATA_DIR/doom3d``, the report's files
    in ``OUT``; an exit status (2: bad input)."""
    from experiments.paper import doom3d

    doom_preset = doom3d.PRESETS[preset]
    doom_out = os.path.join(out, DOOM)
    try:
        doom3d.run(doom_preset, out=doom_out, data_root=os.path.join(data_dir, "doom3d"),
                   progress=progress, results_root=out)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with open(os.path.join(os.path.abspath(doom_out), f"{doom_preset.name}.md")) as handle:
        print(handle.read())
    return 0


def write_report(out: str) -> None:
    """``OUT/REPORT.md`` of every finished table (:func:`experiments.report.build_report`)."""
    report.write_report(out)


def plan_steps(preset: str, out: str, data_dir: str, chunk, progress: bool, only, skip,
               beyond: int) -> list[tuple[str, str, Callable[[], int]]]:
    """``(name, label, run)`` for every table to run, in order; ``run()`` gives its exit
    status, ``label`` what the header line adds to the preset."""
    chosen = [(name, module) for name, module in STEPS
              if (not only or name in only) and name not in skip]
    todo = []
    for name, module in chosen:
        if module == "variance":
            step = partial(variance.run, preset, out, data_dir, chunk, progress)
        else:
            step = partial(run_table, module, preset, out, data_dir, chunk, progress)
        todo.append((name, "", step))
    if beyond and (not only or "variance" in only) and "variance" not in skip:
        todo.append(("variance", f"--seeds {beyond}",
                     partial(variance.run, preset, out, data_dir, chunk, progress,
                             seeds=beyond)))
    if (not only or DOOM in only) and DOOM not in skip:
        todo.append((DOOM, "", partial(run_doom, preset, out, data_dir, progress)))
    return todo


def main(argv=None) -> int:
    parser = rp.parser_for("python -m experiments.run_all", __doc__.split("\n")[0])
    parser.add_argument("--only", help="comma list of tables to run (default all)")
    parser.add_argument("--skip", help="comma list of tables to leave out")
    parser.add_argument("--seeds-beyond", type=int,
                        help="also run Table 5 with this many seeds (0: no)")
    parser.add_argument("--force", action="store_true", help="allow --preset paper on CPU")
    args = parser.parse_args(argv)
    try:
        rp.check_preset(args.preset)
        only, skip = _names(args.only, "--only"), _names(args.skip, "--skip")
        if args.chunk != "auto":
            rp.parse_chunk(args.chunk)
        import jax

        found = device_plan(jax.devices())
        if found["platform"] == "cpu" and args.preset == "paper" and not args.force:
            raise rp.ReproduceError("--preset paper on CPU would take weeks; use --preset cpu, "
                                    "run on an accelerator, or pass --force")
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    chunk = found["chunk"] if args.chunk == "auto" else args.chunk
    beyond = args.seeds_beyond
    if beyond is None:
        beyond = 32 if found["platform"] != "cpu" and args.preset == "paper" else 0
    print(f"devices: {found['count']} x {found['platform']} (memory per device: "
          f"{found['memory_gib'] and round(found['memory_gib'], 1)} GiB); chunk {chunk}")
    failed = []
    for name, label, step in plan_steps(args.preset, args.out, args.data_dir, chunk,
                                        not args.quiet, only, skip, beyond):
        print(f"=== {name} ({args.preset}{' ' + label if label else ''})", flush=True)
        tic = time.perf_counter()
        try:
            code = step()
        except Exception as err:  # one broken table must not stop the others
            print(f"error: {name}: {type(err).__name__}: {err}", file=sys.stderr)
            code = 1
        print(f"=== {name}: {'done' if code == 0 else 'FAILED'} in "
              f"{time.perf_counter() - tic:.0f} s", flush=True)
        if code != 0:
            failed.append(name)
    write_report(args.out)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
