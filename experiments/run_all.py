"""Every table and figure of the paper, most important first, then the report.

    python -m experiments.run_all --preset smoke|cpu|paper [--out results] [--only a,b]
        [--skip a,b] [--seeds-beyond N] [--force]

Order: Table 3 (K x F; its runs also give Tables 1, 2 and Figures 2, 3), Table 2, Table 1,
Table 5 (seed variance), Table 6 (learning speed), Table 7 (maze size), Table 4 (dataset
size), Figure 2, Figure 3, Table 8 (learning rates), Table 9 (Hyper-VIN, value iteration),
size generalisation, the 3D ViZDoom table (``experiments.doom3d``: its rendered datasets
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

from jgppn import reproduce as rp

STEPS = (("2d-varying-k-f", "varying_k_f"), ("2d-varying-k", "varying_k"),
         ("2d-varying-f", "varying_f"), ("variance", "variance"),
         ("2d-learning-speed", "learning_speed"), ("2d-varying-maze-size", "maze_size"),
         ("2d-varying-train-size", "train_size"), ("sensitivity", "sensitivity"),
         ("stability", "stability"), ("lr", "lr"), ("hypervin", "hypervin"),
         ("size-generalisation", "size_generalisation"))
DOOM = "3d-results"  # the 3D table (experiments.doom3d), run after the 2D ones
NAMES = tuple(name for name, _ in STEPS) + (DOOM,)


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
    common = ["--preset", args.preset, "--out", args.out, "--data-dir", args.data_dir,
              "--chunk", chunk] + (["--quiet"] if args.quiet else [])
    todo = [(name, module, []) for name, module in STEPS
            if (not only or name in only) and name not in skip]
    if beyond and (not only or "variance" in only) and "variance" not in skip:
        todo.append(("variance", "variance", ["--seeds", str(beyond)]))
    if (not only or DOOM in only) and DOOM not in skip:
        todo.append((DOOM, "doom3d", None))
    failed = []
    for name, module, extra in todo:
        if extra is None:  # the 3D table: its own command line, its run directories inside
            extra = []     # the results root, its rendered datasets under data-dir/doom3d
            argv = ["--preset", args.preset, "--out", os.path.join(args.out, DOOM),
                    "--data-dir", os.path.join(args.data_dir, "doom3d"), "--results",
                    args.out] + (["--quiet"] if args.quiet else [])
        else:
            argv = common + extra
        print(f"=== {name} ({args.preset}{' ' + ' '.join(extra) if extra else ''})", flush=True)
        tic = time.perf_counter()
        try:
            code = importlib.import_module(f"experiments.{module}").main(argv)
        except Exception as err:  # one broken table must not stop the others
            print(f"error: {name}: {type(err).__name__}: {err}", file=sys.stderr)
            code = 1
        print(f"=== {name}: {'done' if code == 0 else 'FAILED'} in "
              f"{time.perf_counter() - tic:.0f} s", flush=True)
        if code != 0:
            failed.append(name)
    from experiments import report

    report.main(["--out", args.out])
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
