"""The main job on its built-in default: the paper's point in about a minute and a half.

    python -m experiments.demo [--epochs 10] [--train 4000] [--k 10] [--out runs/demo]

Builds 9x9 NEWS mazes (4k/500/500) and trains VIN (K=10, F=5) and GPPN (K=10, F=7) with
l_h 32 / l_q 64 for 10 epochs with the original's optimizer: the setting of the ``cpu``
preset's Table 6 runs. Prints their test %Opt / %Suc / SPL beside value iteration with the
same K, and writes one picture: a test maze (the one with the longest shortest path among
those value iteration with that K solves exactly, so that the mistakes shown are the
planners' own), its optimal policy, each planner's policy with the states it does not solve
optimally in red, and both validation curves. At this scale GPPN learns faster and ends
well above VIN, as in the paper's Tables 2 and 6 (whose own runs are 15x15, 25k mazes,
l_h 150, 30 epochs: ``experiments.paper_cells``). Rerunning resumes the runs in ``--out``.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.io.fileio import read_jsonl
from jgppn.models import PlannerConfig, make_planner
from jgppn.train.run import fit, load_run, restore_best_params
from jgppn.train.training import TrainConfig, split_arrays
from jgppn.worlds.data import build_dataset, save_dataset
from jgppn.worlds.metrics import policy_metrics
from jgppn.worlds.planning import (
    optimal_actions,
    optimal_distances,
    unreachable_distance,
    value_iteration_actions,
)

PLANNERS = {"vin": dict(k=10, f=5), "gppn": dict(k=10, f=7)}  # the cpu preset's best


def telling_maze(mechanism, mazes, goal_maps, vi_optimal) -> int:
    """The test maze to draw: the one with the longest shortest path among those that value
    iteration with the planners' K solves exactly (``vi_optimal`` [N] == 1), so that a
    planner's mistakes there are its own, not the horizon of K iterations."""
    distances = np.asarray(optimal_distances(mechanism, mazes, goal_maps))
    big = unreachable_distance(goal_maps.shape[1], goal_maps.shape[-1])
    longest = np.where(distances < big, distances, 0).max(axis=(1, 2, 3))
    solvable = vi_optimal >= 1.0
    return int(np.argmax(np.where(solvable, longest, -1)) if solvable.any()
               else np.argmax(longest))


def greedy_actions(config: PlannerConfig, params, mazes, goal_maps):
    """int32 [N, O, S, S]: the argmax action of the planner's logits at every state."""
    logits = make_planner(config).apply({"params": params}, jnp.asarray(mazes),
                                        jnp.asarray(goal_maps))
    return jnp.argmax(logits, axis=1).astype(jnp.int32)


def draw(path, mechanism, maze, goal_map, optimal, policies, curves):
    """One PNG: optimal policy, each planner's policy with its mistakes, learning curves."""
    import matplotlib.pyplot as plt  # headless, matplotlib falls back to Agg by itself

    from jgppn.analysis import plot

    fig, axes = plt.subplots(1, 2 + len(policies), figsize=(4.2 * (2 + len(policies)), 4.2))
    plot.draw_policy(maze, optimal, mechanism, goal=goal_map, ax=axes[0],
                     title="optimal policy")
    for ax, (name, actions) in zip(axes[1:], policies.items(), strict=False):
        plot.draw_policy_errors(maze, goal_map, actions, mechanism, ax=ax, title=name)
    plot.plot_learning_curves(list(curves.values()), labels=list(curves), ax=axes[-1],
                              title="learning curves")
    fig.tight_layout()
    plot.save(fig, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mechanism", default="news")
    parser.add_argument("--size", type=int, default=9)
    parser.add_argument("--train", type=int, default=4000, help="training mazes")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--k", type=int, default=PLANNERS["gppn"]["k"],
                        help="planning iterations K of both planners and value iteration")
    parser.add_argument("--out", default=os.path.join("runs", "demo"))
    args = parser.parse_args(argv)
    start = time.perf_counter()
    mech, size = args.mechanism, args.size
    data_path = os.path.abspath(os.path.join(args.out, f"data_{mech}_{size}_{args.train}.npz"))
    held_out = max(args.train // 8, 1)
    dataset = build_dataset(0, mech, size, args.train, held_out, held_out, progress=False)
    save_dataset(dataset, data_path)
    print(f"{size}x{size} {mech} mazes: {len(dataset.train)} train / {len(dataset.valid)} "
          f"valid / {len(dataset.test)} test, built in {dataset.meta['build_seconds']:.1f} s")

    test = dataset.test
    k = args.k
    vi = value_iteration_actions(mech, test.mazes, test.goal_maps, k)
    vi_metrics = policy_metrics(mech, test.mazes, test.goal_maps, vi)
    rows = [("value iteration", f"K={k}", "-", float(np.mean(vi_metrics.optimal)),
             float(np.mean(vi_metrics.success)), float(np.mean(vi_metrics.spl)), "-")]
    index = telling_maze(mech, test.mazes, test.goal_maps, np.asarray(vi_metrics.optimal))
    maze, goal_map = test.mazes[index], test.goal_maps[index]
    policies, curves = {}, {}
    sample = split_arrays(mech, test)
    for model, kf in PLANNERS.items():
        kf = {**kf, "k": k}
        planner = PlannerConfig(model=model, mechanism=mech, l_h=32, l_q=64, **kf)
        config = TrainConfig(planner, epochs=args.epochs)
        run_dir = os.path.join(args.out, model)
        print(f"\n{model.upper()} K={kf['k']} F={kf['f']}, {args.epochs} epochs -> {run_dir}")
        summary = fit(config, dataset, seed=0, run_dir=run_dir, resume=True,
                      data_path=data_path)
        rows.append((model.upper(), f"K={kf['k']} F={kf['f']}", f"{summary['num_params']:,}",
                     summary["test_opt"], summary["test_suc"], summary["test_spl"],
                     f"{summary['train_mazes_per_second']:.0f}"))
        record, _ = load_run(run_dir)
        params, _ = restore_best_params(run_dir, config, record, sample)
        policies[f"{model.upper()} policy"] = np.asarray(
            greedy_actions(planner, params, maze[None], goal_map[None])[0])
        curves[model.upper()] = [r["val_opt"] for r in
                                 read_jsonl(os.path.join(run_dir, "history.jsonl"))]

    optimal = np.asarray(optimal_actions(jax.random.key(0), mech, maze[None],
                                         goal_map[None])[0])
    png = os.path.abspath(os.path.join(args.out, "demo.png"))
    draw(png, mech, maze, goal_map, optimal, policies, curves)

    print(f"\ntest split ({len(test)} mazes), {jax.devices()[0].platform}:")
    print("| planner | setting | params | %Opt | %Suc | SPL x100 | train mazes/s |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for name, setting, params, opt, suc, spl, speed in rows:
        print(f"| {name} | {setting} | {params} | {100 * opt:.1f} | {100 * suc:.1f} | "
              f"{100 * spl:.1f} | {speed} |")
    print(f"\npicture: {png}")
    print(f"total {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
