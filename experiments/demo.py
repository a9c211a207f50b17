"""The main job on a small built-in default: build a small 15x15 NEWS dataset, print its
statistics and a maze, train VIN and GPPN for a few epochs, and compare them with the value
iteration baseline.

    python -m experiments.demo [--train 500] [--epochs 2] [--k 10] [--out runs/demo]

At the paper's settings (25k mazes, 30 epochs) use ``experiments.train`` on a GPU.
"""

from __future__ import annotations

import argparse
import os

import jax
import numpy as np

from jgppn.data import build_dataset, save_dataset
from jgppn.data import main as data_main
from jgppn.metrics import policy_metrics
from jgppn.models import PlannerConfig
from jgppn.planning import value_iteration_actions
from jgppn.run import fit
from jgppn.training import HParams, TrainConfig


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mechanism", default="news")
    parser.add_argument("--size", type=int, default=15)
    parser.add_argument("--train", type=int, default=500, help="training mazes")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--out", default=os.path.join("runs", "demo"))
    args = parser.parse_args(argv)

    data_path = os.path.join(args.out, "data.npz")
    dataset = build_dataset(0, args.mechanism, args.size, args.train, args.train // 5,
                            args.train // 5)
    save_dataset(dataset, data_path)
    print(f"built {data_path} in {dataset.meta['build_seconds']:.1f} s")
    data_main(["info", data_path])

    test = dataset.test
    vi = value_iteration_actions(args.mechanism, test.mazes, test.goal_maps, args.k)
    vi_metrics = policy_metrics(args.mechanism, test.mazes, test.goal_maps, vi)
    rows = [("value iteration", f"K={args.k}", 0, float(np.mean(vi_metrics.optimal)),
             float(np.mean(vi_metrics.success)), "-")]
    for model, f in (("vin", 5), ("gppn", 9)):
        config = TrainConfig(PlannerConfig(model=model, mechanism=args.mechanism, k=args.k,
                                           f=f), epochs=args.epochs)
        run_dir = os.path.join(args.out, model)
        print(f"\ntraining {model.upper()} K={args.k} F={f} for {args.epochs} epochs "
              f"on {len(dataset.train)} mazes -> {run_dir}")
        summary = fit(config, dataset, seed=0, run_dir=run_dir, hparams=HParams(),
                      resume=True, data_path=os.path.abspath(data_path))
        rows.append((model.upper(), f"K={args.k} F={f}", summary["num_params"],
                     summary["test_opt"], summary["test_suc"],
                     f"{summary['train_mazes_per_second']:.0f}"))

    print(f"\ntest split ({len(test)} mazes), {jax.devices()[0].platform}:")
    print("| planner | setting | params | %Opt | %Suc | train mazes/s |")
    print("|---|---|---:|---:|---:|---:|")
    for name, setting, params, opt, suc, speed in rows:
        print(f"| {name} | {setting} | {params:,} | {100 * opt:.1f} | {100 * suc:.1f} | "
              f"{speed} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
