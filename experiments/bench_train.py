"""Throughput of the real training loop: ``python -m experiments.bench_train``.

Unlike :mod:`experiments.bench_models` (one jitted step on random tensors), this times what a
training run executes: :func:`jgppn.training.run_epoch` (shuffling, the ``lax.scan`` over
batches, clipped RMSprop, per-batch %Opt/%Suc, then the validation pass) and
:func:`jgppn.training.evaluate_params` (forward + the exact %Opt/%Suc metric), on a generated
15x15 NEWS dataset, after compilation, with ``block_until_ready``.

Columns: train mazes/s (training mazes of an epoch / the epoch's time, its short validation
pass of one batch included), eval mazes/s, and compile seconds of an epoch and of evaluation.
Best of ``--repeats`` timings; the bracketed ``[cpu]`` numbers divide by this process's CPU
time over the cores instead of the wall clock (an idle-machine estimate when other processes
share the cores). The "matmul GFLOP/s" column calibrates the machine at that moment: the best
rate of GPPN's recurrent matmul shape ([1800,150]x[150,704] float32, a micro-batch of 8
15x15 mazes), timed right before the row's model. Shared VMs drift by 10-30% over an hour;
a low value flags a slow window, though memory-bound work can slow down more than it shows.
The "bound" columns divide that rate by the matrix-multiply FLOPs the row's epoch and
evaluation do per maze (counted from their jaxprs by :func:`jgppn.flops.matmul_flops`,
backward passes included): how fast the row would run at that moment if its matmuls ran at
the calibration rate and nothing else took any time (a float32 rate: bfloat16 rows can beat
it).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp

from jgppn.data import build_dataset
from jgppn.flops import matmul_flops
from jgppn.models import PlannerConfig
from jgppn.training import (
    HParams,
    TrainConfig,
    check_hparams,
    evaluate_params,
    jit_evaluate,
    jit_init_state,
    jit_run_epoch,
    micro_batch_size,
    prepare_data,
    run_epoch,
)

CORES = len(os.sched_getaffinity(0))

GPPN, VIN = PlannerConfig(model="gppn", k=20, f=9), PlannerConfig(model="vin", k=20, f=5)
# name -> (planner, micro_batch); micro_batch 0 is automatic, a large one the whole batch
VARIANTS = {
    "gppn": (GPPN, 0),
    "gppn-whole-batch": (GPPN, 1 << 30),
    "gppn-bf16": (dataclasses.replace(GPPN, dtype="bfloat16"), 0),
    "vin": (VIN, 0),
    "vin-whole-batch": (VIN, 1 << 30),
    "vin-bf16": (dataclasses.replace(VIN, dtype="bfloat16"), 0),
    "hypervin": (PlannerConfig(model="hypervin", k=20, f=3), 0),
}


def timed(fn, repeats: int) -> tuple[float, float]:
    """Best (wall seconds, process CPU seconds / cores) of ``repeats`` calls of ``fn``."""
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, (time.process_time() - cpu) / CORES)
    return best_wall, best_cpu


CALIBRATION_SHAPE = (1800, 150, 704)  # GPPN's h·[w_hh | taps] per micro-batch of 8 mazes
CALIBRATION_DOTS = 50


@jax.jit
def _calibration_loop(a, w):
    def body(i, x):  # each product feeds the next, as in the recurrence
        return jnp.tanh(jnp.dot(x, w)[:, :x.shape[1]])

    return jax.lax.fori_loop(0, CALIBRATION_DOTS, body, a)


def matmul_gflops(repeats: int) -> float:
    """Best float32 GFLOP/s of the calibration matmul chain on this machine, now."""
    m, k, n = CALIBRATION_SHAPE
    a = jax.random.normal(jax.random.key(0), (m, k))
    w = jax.random.normal(jax.random.key(1), (k, n)) / k
    jax.block_until_ready(_calibration_loop(a, w))
    wall, _ = timed(lambda: _calibration_loop(a, w), repeats)
    return 2 * m * k * n * CALIBRATION_DOTS / wall / 1e9


def bench(config: TrainConfig, data, batches: int, repeats: int) -> dict:
    """Mazes/s and compile seconds of an epoch and of evaluation, and their matmul FLOPs."""
    batch_size = config.batch_size
    hparams = check_hparams(HParams())
    state = jit_init_state(config, jax.random.key(0), hparams, data.train)
    flops_train = matmul_flops(run_epoch, config, state, hparams, data, static_argnums=(0,))
    flops_eval = matmul_flops(evaluate_params, config, state.params, data.test,
                              static_argnums=(0,))

    tic = time.perf_counter()
    epoch = jit_run_epoch.lower(config, state, hparams, data).compile()
    compile_train = time.perf_counter() - tic
    tic = time.perf_counter()
    evaluate = jit_evaluate.lower(config, state.params, data.test).compile()
    compile_eval = time.perf_counter() - tic

    holder = [state]

    def one_epoch():
        holder[0], metrics = epoch(holder[0], hparams, data)
        return metrics

    one_epoch()
    train_wall, train_cpu = timed(one_epoch, repeats)
    evaluate(holder[0].params, data.test)
    eval_wall, eval_cpu = timed(lambda: evaluate(holder[0].params, data.test), repeats)
    n_train, n_eval = batches * batch_size, data.test.mazes.shape[0]
    return {"train": n_train / train_wall, "train_cpu": n_train / train_cpu,
            "eval": n_eval / eval_wall, "eval_cpu": n_eval / eval_cpu,
            "compile_train": compile_train, "compile_eval": compile_eval,
            "flops_train": flops_train / n_train, "flops_eval": flops_eval / n_eval}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="gppn,vin",
                        help=f"comma-separated, from {','.join(VARIANTS)}")
    parser.add_argument("--batches", type=int, default=6, help="training batches per epoch")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--eval-mazes", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--micro-batch", type=int, default=None,
                        help="override every variant's micro-batch (0: automatic)")
    args = parser.parse_args(argv)
    names = [m.strip() for m in args.models.split(",") if m.strip()]
    unknown = [m for m in names if m not in VARIANTS]
    if unknown or not names:
        parser.error(f"unknown --models {unknown or args.models!r}; choose from "
                     f"{', '.join(VARIANTS)}")
    if min(args.batches, args.batch_size, args.eval_mazes, args.repeats) < 1:
        parser.error("--batches, --batch-size, --eval-mazes and --repeats must be >= 1")
    if args.micro_batch is not None and args.micro_batch < 0:
        parser.error(f"--micro-batch must be >= 0, got {args.micro_batch}")

    dataset = build_dataset(0, "news", 15, args.batches * args.batch_size, args.batch_size,
                            args.eval_mazes, progress=False)
    data = prepare_data(dataset)
    print(f"jax {jax.__version__} on {CORES} CPU cores ({jax.default_backend()}); 15x15 NEWS, "
          f"batch {args.batch_size}, {args.batches} batches + {args.batch_size} validation "
          f"mazes per epoch, eval on {args.eval_mazes} mazes; load average "
          f"{os.getloadavg()[0]:.1f} at start")
    head = ["model", "train mazes/s", "[cpu]", "eval mazes/s", "[cpu]", "compile epoch s",
            "compile eval s", "matmul GFLOP/s", "bound train", "bound eval"]
    print("| " + " | ".join(head) + " |\n|---|" + "---:|" * (len(head) - 1), flush=True)
    for name in names:
        p, micro = VARIANTS[name]
        micro = micro if args.micro_batch is None else args.micro_batch
        config = TrainConfig(planner=p, batch_size=args.batch_size,
                             eval_batch_size=args.batch_size, micro_batch=micro)
        gflops = matmul_gflops(args.repeats)
        r = bench(config, data, args.batches, args.repeats)
        label = f"{name} K={p.k} F={p.f} micro {micro_batch_size(config, args.batch_size, 15)}"
        print(f"| {label} | {r['train']:.1f} | {r['train_cpu']:.1f} | {r['eval']:.1f} | "
              f"{r['eval_cpu']:.1f} | {r['compile_train']:.1f} | {r['compile_eval']:.1f} | "
              f"{gflops:.0f} | {gflops * 1e9 / r['flops_train']:.1f} | "
              f"{gflops * 1e9 / r['flops_eval']:.1f} |",
              flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
