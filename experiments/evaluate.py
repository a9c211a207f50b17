"""Re-evaluate a saved run's selected model on any dataset (either file layout).

    python -m experiments.evaluate RUN_DIR [--data PATH] [--splits valid,test]
"""

from __future__ import annotations

import argparse
import json
import sys

from jgppn.data import load_dataset
from jgppn.run import load_run, restore_best_params
from jgppn.training import jit_evaluate, split_arrays


def evaluate_run(run_dir: str, data: str | None = None, splits=("train", "valid", "test")):
    """{split: {"loss", "opt", "suc", "spl", "mazes"}} of the run's best-by-validation
    model (fractions; SPL as :mod:`jgppn.metrics` defines it)."""
    record, config = load_run(run_dir)
    path = data or record.get("data")
    if not path:
        raise ValueError(f"{run_dir}: the run names no dataset; pass --data")
    dataset = load_dataset(path, mechanism=config.planner.mechanism)
    results = {"data": path, "size": dataset.size, "trained_size": record.get("size")}
    params = None
    for name in splits:
        split = split_arrays(dataset.mechanism, dataset.split(name))
        if len(dataset.split(name)) == 0:
            continue
        if params is None:
            params, results["best_epoch"] = restore_best_params(run_dir, config, record, split)
        results[name] = split_result(config, params, split)
    return results


def split_result(config, params, split) -> dict:
    """``{"loss", "opt", "suc", "spl", "mazes"}`` of ``params`` on one split's arrays."""
    loss, opt, suc, spl = (float(v) for v in jit_evaluate(config, params, split))
    return {"loss": loss, "opt": opt, "suc": suc, "spl": spl,
            "mazes": int(split.mazes.shape[0])}


def split_line(name: str, r: dict) -> str:
    """The printed line of one split's :func:`split_result` (%Opt, %Suc and SPL x 100)."""
    return (f"{name:5s}  %Opt {100 * r['opt']:6.2f}  %Suc {100 * r['suc']:6.2f}  "
            f"SPL {100 * r['spl']:6.2f}  loss {r['loss']:.4f}  ({r['mazes']} mazes)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.evaluate",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("run_dir")
    parser.add_argument("--data", help="dataset file (default: the run's own)")
    parser.add_argument("--splits", default="train,valid,test")
    args = parser.parse_args(argv)
    try:
        results = evaluate_run(args.run_dir, args.data, tuple(args.splits.split(",")))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for name in args.splits.split(","):
        if name in results:
            print(split_line(name, results[name]))
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
