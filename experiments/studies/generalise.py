"""Evaluate trained planners on larger mazes than they were trained on, K fixed and scaled.

    python -m experiments.studies.generalise --planners gppn-news-15,vin-news-15 \
        [--sizes 28,49] [--mazes 200] [--out results_cpu/size-generalisation/paper-planners]

``--planners`` takes shipped pretrained names (``jgppn.pretrained_names()``) or run
directories. Each planner is evaluated (no training) on fresh test mazes of each size
(dataset seed 1, ``--mazes`` each), once with its trained K and once with K scaled by the
size ratio (K' = round(K m' / m)); at its own size on the same number of fresh mazes. Writes
``table.md`` and ``generalisation.json`` (atomically; finished cells are read back on a
rerun; not ``result.json``, which ``experiments.report`` reads as a table of its own).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

from jgppn.cli.flags import int_list
from jgppn.io.fileio import read_json, write_json
from jgppn.models import PlannerConfig
from jgppn.train.training import TrainConfig, jit_evaluate, split_arrays
from jgppn.worlds.data import build_dataset


def load_planner(name: str):
    """``(label, PlannerConfig, params, trained size)`` of a pretrained name or a run dir."""
    if os.path.isdir(name):
        from jgppn.train.run import load_run, restore_best_params

        record, config = load_run(name)
        sample = build_dataset(0, config.planner.mechanism, record["size"], 0, 0, 1,
                               progress=False).test
        params, _ = restore_best_params(name, config, record,
                                        split_arrays(config.planner.mechanism, sample))
        return os.path.basename(os.path.normpath(name)), config.planner, params, record["size"]
    from jgppn.weights.pretrained_models import pretrained, pretrained_info

    config, params = pretrained(name)
    return name, config, params, pretrained_info(name)["trained"]["size"]


def fingerprint(params) -> str:
    """A short hash of the parameters' values: cached cells are reused only for the same
    planner (a re-exported or further-trained planner of the same name is evaluated anew)."""
    import hashlib

    import jax
    import numpy as np

    digest = hashlib.sha1()
    for leaf in jax.tree.leaves(params):
        digest.update(np.ascontiguousarray(np.asarray(leaf, np.float32)).tobytes())
    return digest.hexdigest()[:16]


def cells_for(k: int, trained: int, sizes) -> list[tuple[int, str, int]]:
    """(size, mode, K) cells: the trained size once, each larger size fixed and scaled."""
    cells = [(trained, "trained", k)]
    for m in sizes:
        cells.append((m, "fixed", k))
        scaled = max(1, round(k * m / trained))
        if scaled != k:
            cells.append((m, "scaled", scaled))
    return cells


def evaluate(config: PlannerConfig, params, size: int, k: int, mazes: int, seed: int = 1):
    dataset = build_dataset(seed, config.mechanism, size, 0, 0, mazes, progress=False)
    split = split_arrays(config.mechanism, dataset.test)
    planner = dataclasses.replace(config, k=k)
    tic = time.perf_counter()
    loss, opt, suc, spl = jit_evaluate(TrainConfig(planner=planner), params, split)
    return {"opt": float(opt), "suc": float(suc), "spl": float(spl), "loss": float(loss),
            "seconds": round(time.perf_counter() - tic, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.studies.generalise",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--planners", required=True,
                        help="comma list of pretrained names or run directories")
    parser.add_argument("--sizes", default="28,49", help="comma list of test maze sizes")
    parser.add_argument("--mazes", type=int, default=200, help="test mazes per size")
    parser.add_argument("--out", default="results_cpu/size-generalisation/paper-planners")
    args = parser.parse_args(argv)
    try:
        sizes = list(int_list("--sizes", args.sizes, minimum=5))
    except ValueError as err:
        parser.error(f"{err} (mazes are at least 5x5)")
    if args.mazes < 1:
        parser.error(f"--mazes {args.mazes}: give at least 1")
    result_path = os.path.join(args.out, "generalisation.json")
    done = {(r["planner"], r.get("params"), r["size"], r["k"]): r for r in (
        read_json(result_path)["rows"] if os.path.exists(result_path) else [])
        if r["mazes"] == args.mazes}
    rows = []
    for name in [n for n in args.planners.split(",") if n]:
        try:
            label, config, params, trained = load_planner(name)
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        params_hash = fingerprint(params)
        for size, mode, k in cells_for(config.k, trained, sizes):
            row = done.get((label, params_hash, size, k))
            if row is None:
                row = {"planner": label, "params": params_hash, "model": config.model,
                       "mechanism": config.mechanism,
                       "f": config.f, "trained_size": trained, "size": size, "mode": mode,
                       "k": k, "mazes": args.mazes,
                       **evaluate(config, params, size, k, args.mazes)}
            rows.append(row)
            print(json.dumps(row), flush=True)
            write_json(result_path, {"rows": rows + [r for key, r in done.items()
                                                     if r not in rows]})
    lines = ["| planner | trained on | tested on | K | K value | %Opt | %Suc | SPL x100 |",
             "|---|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['planner']} | {r['trained_size']}x{r['trained_size']} | "
                     f"{r['size']}x{r['size']} | {r['mode']} | {r['k']} | "
                     f"{100 * r['opt']:.1f} | {100 * r['suc']:.1f} | {100 * r['spl']:.1f} |")
    text = ("# Size generalisation of trained planners (evaluation only)\n\n"
            f"Fresh test mazes (dataset seed 1), {args.mazes} per size; K as trained (fixed) "
            "and scaled by the size ratio.\n\n" + "\n".join(lines) + "\n")
    os.makedirs(args.out, exist_ok=True)
    from jgppn.io.fileio import atomic_open

    with atomic_open(os.path.join(args.out, "table.md"), "w") as handle:
        handle.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
