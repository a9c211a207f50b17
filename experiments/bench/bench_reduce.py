"""XLA:CPU's reductions over a short leading axis: ``python -m experiments.bench.bench_reduce``.

Summing a stack of per-step maps over its step axis (``x.sum(0)`` of ``[K, ...]``, K small,
the rest large) is a reduction over the major dimension, which XLA:CPU ran far slower than
the same sum written as a dot with a vector of ones, or than a sum over the minor axis of
the same number of floats. Hyper-VIN's hand-written backward pass
(:mod:`jgppn.models.hypervin`) scatter-adds its sparse cotangents instead of summing such a
stack; this command prints the three timings for a few shapes (milliseconds, best of
``--repeats`` timings of ``--calls`` calls each, after compilation, with
``block_until_ready``), so the choice can be re-checked as JAX changes.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp

# (shape, what it is): Hyper-VIN's stacked q cotangents at Table 10's sizes (K=20, a
# micro-batch of 2 15x15 mazes, l_q 300, flattened and not), and a long leading axis.
SHAPES = (((20, 135000), "K=20 steps x (2 mazes x 225 cells x l_q 300)"),
          ((20, 450, 300), "the same stack, 3-d"),
          ((20, 1800, 150), "K=20 x (8 mazes x 225 cells x 150)"),
          ((1800, 600), "a long leading axis (8 mazes x 225 cells, 600 channels)"))


def best_ms(fn, x, calls: int, repeats: int) -> float:
    fn = jax.jit(fn)
    jax.block_until_ready(fn(x))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            out = fn(x)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - start) / calls)
    return 1e3 * best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if min(args.calls, args.repeats) < 1:
        parser.error("--calls and --repeats must be >= 1")
    print(f"jax {jax.__version__} on {len(os.sched_getaffinity(0))} CPU cores "
          f"({jax.default_backend()}); float32; load average {os.getloadavg()[0]:.1f} at start")
    print("| shape | what | x.sum(0) ms | tensordot(ones, x) ms | x.reshape(-1, n0).sum(-1) ms |")
    print("|---|---|---:|---:|---:|")
    for shape, what in SHAPES:
        x = jnp.ones(shape, jnp.float32)
        major = best_ms(lambda a: a.sum(0), x, args.calls, args.repeats)
        dot = best_ms(lambda a: jnp.tensordot(jnp.ones(a.shape[0], a.dtype), a, 1), x,
                      args.calls, args.repeats)
        minor = best_ms(lambda a: a.reshape(-1, a.shape[0]).sum(-1), x, args.calls,
                        args.repeats)
        print(f"| {list(shape)} | {what} | {major:.3f} | {dot:.3f} | {minor:.3f} |", flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
