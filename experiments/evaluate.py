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
    """{split: {"loss", "opt", "suc"}} of the run's best-by-validation model."""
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
        loss, opt, suc = (float(v) for v in jit_evaluate(config, params, split))
        results[name] = {"loss": loss, "opt": opt, "suc": suc, "mazes": len(dataset.split(name))}
    return results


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
            r = results[name]
            print(f"{name:5s}  %Opt {100 * r['opt']:6.2f}  %Suc {100 * r['suc']:6.2f}  "
                  f"loss {r['loss']:.4f}  ({r['mazes']} mazes)")
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
