"""Memory and time of a deep training step: ``python -m experiments.bench.bench_memory``.

For each (maze size S, depth K) and planner, with and without ``remat=-1``: the bytes of one
optimizer step (loss, gradients and RMSprop update of a whole batch in one pass,
``micro_batch`` = batch) from XLA's memory analysis of the compiled program
(:func:`jgppn.train.memory.step_memory`; no data, nothing allocated), and with ``--time`` the
seconds of that step on random mazes (best of ``--repeats``, after compiling). Memory
figures do not depend on the machine's load; times do. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.models import PlannerConfig
from jgppn.models.config import resolve_impl
from jgppn.train.memory import GIB, compiled_memory, training_step
from jgppn.train.settings import TrainConfig

CELLS = ((15, 30), (35, 600), (100, 5000))
MODELS = ("vin", "gppn", "dtvin")
WIDTHS = {"vin": dict(l_h=16, l_q=4), "gppn": dict(l_h=16), "dtvin": dict(l_h=16, l_q=4)}


def config(model: str, k: int, remat: int, batch: int, impl: str) -> TrainConfig:
    planner = PlannerConfig(model=model, k=k, f=3, remat=remat, impl=impl, **WIDTHS[model])
    return TrainConfig(planner=planner, batch_size=batch, micro_batch=batch)


def concrete(args, seed: int = 0):
    """Random arguments shaped like ``args`` (0/1 mazes, labels < 4, distances < S)."""
    rng = np.random.default_rng(seed)
    params, opt_state, hparams, split, order = args

    def fill(x):
        return jnp.asarray(0.1 * rng.standard_normal(x.shape), x.dtype)

    params = jax.tree.map(fill, params)
    opt_state = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), opt_state)
    mazes = jnp.asarray(rng.random(split.mazes.shape) < 0.7, jnp.uint8)
    goals = jnp.zeros(split.goal_maps.shape, jnp.uint8).at[:, 0, 1, 1].set(1)
    actions = jnp.asarray(rng.integers(0, 4, split.actions.shape), jnp.uint8)
    distances = jnp.asarray(rng.integers(0, split.mazes.shape[-1], split.distances.shape),
                            jnp.int32)
    split = type(split)(mazes, goals, actions, distances)
    order = jnp.arange(order.shape[1], dtype=jnp.int32)[None]
    return params, opt_state, jax.tree.map(jnp.asarray, hparams), split, order


def measure(cfg: TrainConfig, size: int, timed: bool, repeats: int) -> dict:
    step, abstract_args = training_step(cfg)
    args = abstract_args(size)
    start = time.perf_counter()
    compiled = jax.jit(step).lower(*args).compile()
    row = {"compile_s": time.perf_counter() - start, "memory": compiled_memory(compiled)}
    if timed:
        real = concrete(args)
        jax.block_until_ready(compiled(*real))
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(compiled(*real))
            best = min(best, time.perf_counter() - start)
        row["step_s"] = best
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--impl", default="auto", help="planner impl (auto: the backend's)")
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--cells", default=",".join(f"{s}x{k}" for s, k in CELLS),
                        help="comma-separated SIZExK")
    parser.add_argument("--time", default="", help="comma-separated SIZExK cells to time too")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    cells = [tuple(int(v) for v in c.split("x")) for c in args.cells.split(",")]
    timed = {tuple(int(v) for v in c.split("x")) for c in args.time.split(",") if c}
    print(f"batch {args.batch}, impl {args.impl}, backend {jax.default_backend()}, "
          f"widths {WIDTHS}, F 3")
    print("| S | K | model | impl | remat | step memory (GiB) | temporaries (GiB) | "
          "step (s) | compile (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for size, k in cells:
        for model in args.models.split(","):
            for remat in (0, -1):
                cfg = config(model, k, remat, args.batch, args.impl)
                row = measure(cfg, size, (size, k) in timed, args.repeats)
                mem = row["memory"]
                step_s = f"{row['step_s']:.3f}" if "step_s" in row else "–"
                print(f"| {size} | {k} | {model} | {resolve_impl(cfg.planner)} | {remat} | "
                      f"{mem.total / GIB:.3f} | {mem.temp / GIB:.3f} | {step_s} | "
                      f"{row['compile_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
