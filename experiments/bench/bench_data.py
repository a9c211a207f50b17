"""Throughput of maze generation with labels and of the exact %Opt/%Suc metric.

    python -m experiments.bench.bench_data [--batch 1024] [--repeats 5]

Prints mazes/s measured after compilation, next to the original implementation's rates on
the same kind of 2-core machine (shared/reference/original-implementation.md).
"""

from __future__ import annotations

import argparse
import time

import jax

from jgppn.worlds.mazes import generate_mazes_and_goals
from jgppn.worlds.metrics import policy_metrics
from jgppn.worlds.planning import optimal_actions, optimal_distances

# mazes/s of the authors' code here (generation with labels; the metric alone).
ORIGINAL = {("news", 15): 266, ("moore", 15): 144, ("diffdrive", 15): 81, ("news", 28): 69}
ORIGINAL_METRIC = 290


def _rate(fn, batch: int, repeats: int) -> tuple[float, float]:
    start = time.perf_counter()
    jax.block_until_ready(fn(0))
    compile_s = time.perf_counter() - start
    best = float("inf")
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(i + 1))
        best = min(best, time.perf_counter() - start)
    return batch / best, compile_s


def generation(mechanism: str, size: int, batch: int):
    def run(seed):
        maze_key, label_key = jax.random.split(jax.random.key(seed))
        mazes, maps, _ = generate_mazes_and_goals(maze_key, batch, size, mechanism)
        return optimal_actions(label_key, mechanism, mazes, maps)
    return run


def metric(mechanism: str, size: int, batch: int, precomputed: bool):
    mazes, maps, _ = generate_mazes_and_goals(jax.random.key(0), batch, size, mechanism)
    distances = optimal_distances(mechanism, mazes, maps) if precomputed else None

    def run(seed):
        actions = jax.random.randint(jax.random.key(seed), maps.shape, 0, 4)
        return policy_metrics(mechanism, mazes, maps, actions, distances=distances)
    return run


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, batch {args.batch}\n")
    print("| work | mazes/s | original | speed-up | compile s |")
    print("|---|---:|---:|---:|---:|")
    for (mech, size), original in ORIGINAL.items():
        rate, compile_s = _rate(generation(mech, size, args.batch), args.batch, args.repeats)
        print(f"| generation + labels, {mech} {size}x{size} | {rate:,.0f} | {original} | "
              f"{rate / original:,.0f}x | {compile_s:.1f} |")
    for precomputed in (False, True):
        rate, compile_s = _rate(metric("news", 15, args.batch, precomputed), args.batch,
                                args.repeats)
        what = "policy search only (optimal distances given)" if precomputed else "both searches"
        print(f"| exact %Opt/%Suc, news 15x15, {what} | {rate:,.0f} | {ORIGINAL_METRIC} | "
              f"{rate / ORIGINAL_METRIC:,.0f}x | {compile_s:.1f} |")


if __name__ == "__main__":
    main()
