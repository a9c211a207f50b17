"""Throughput of the real training loop: ``python -m experiments.bench.bench_train``.

Unlike :mod:`experiments.bench.bench_models` (one jitted step on random tensors), this times what a
training run executes: :func:`jgppn.train.training.run_epoch` (shuffling, the ``lax.scan`` over
batches, clipped RMSprop, per-batch %Opt/%Suc, then the validation pass) and
:func:`jgppn.train.training.evaluate_params` (forward + the exact %Opt/%Suc metric), on a generated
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
evaluation do per maze (counted from their jaxprs by :func:`jgppn.analysis.flops.matmul_flops`,
backward passes included): how fast the row would run at that moment if its matmuls ran at
the calibration rate and nothing else took any time (a float32 rate: bfloat16 rows can beat
it).

A second table gives each row's compiled programs' memory from XLA's memory analysis
(``Compiled.memory_analysis()``, MiB): temp (scratch buffers: activations, the residuals the
backward pass keeps), argument, output and generated-code bytes, and their total
(argument + output + temp − output bytes aliased to arguments), for the epoch program (its
``lax.scan`` runs the training step; the training split is its argument) and the
evaluation program. ``--remat n`` checkpoints every row's recurrence (see
``PlannerConfig.remat``).

``--memory-only`` runs nothing: it compiles, on abstract shapes (``jax.ShapeDtypeStruct``),
one training batch (an epoch of one batch and a one-maze validation pass) and one
evaluation batch of each ``--models`` row at ``--size``/``--k``/``--f``/``--l-h``, with remat
off and on (``--remat``, default -1: every round(√K) steps), on the whole batch unless
``--micro-batch`` says otherwise (as an accelerator runs it), and prints the same memory
figures. They are this backend's program's: compiled on CPU they estimate a GPU's, whose
buffers and fusions differ a little; the default ``impl`` "auto" compiles the form this
backend would run ("custom" on CPU), ``--impl conv`` the one a GPU runs. For example, a 64x64
GPPN at K=128, batch 32, l_h 150, F=9, as a GPU would train it::

    python -m experiments.bench.bench_train --memory-only --models gppn --size 64 --k 128 \
        --f 9 --l-h 150 --batch-size 32 --impl conv

``--progress`` compiles every row's epoch with the drivers' in-epoch progress callback
(:func:`jgppn.train.training.scan_batches` calling a
:class:`jgppn.io.progress.BatchProgress` whose bar
is disabled, started before each epoch as the drivers do): its rows ("progress" in the
label) time the callback's cost, to set beside the same rows without it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp

from jgppn.analysis.flops import matmul_flops
from jgppn.io.progress import BatchProgress
from jgppn.models import PlannerConfig
from jgppn.models.config import impl_for_backend
from jgppn.models.remat import check_remat, segment_length
from jgppn.train.training import (
    HParams,
    SplitArrays,
    TrainConfig,
    TrainData,
    check_hparams,
    evaluate_params,
    init_state,
    jit_evaluate,
    jit_init_state,
    jit_run_epoch,
    micro_batch_size,
    prepare_data,
    run_epoch,
)
from jgppn.worlds.data import build_dataset
from jgppn.worlds.mazes import MIN_SIZE
from jgppn.worlds.mechanisms import get_mechanism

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
    # the paper's Hyper-VIN table (and the paper-scale cell): half the hidden sizes
    "hypervin-half": (PlannerConfig(model="hypervin", k=20, f=3, l_h=75, l_q=300), 0),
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


MEMORY_FIELDS = ("temp", "argument", "output", "generated_code", "total")
MIB = 2 ** 20


def memory_stats(compiled) -> dict | None:
    """Bytes of a compiled program from XLA's memory analysis: ``temp`` (XLA's buffer
    assignment packs every temporary, reuse included, into this one allocation),
    ``argument``, ``output``, ``alias`` (output bytes that share an argument's buffer),
    ``generated_code``, and ``total`` = argument + output + temp − alias, the device memory
    the program needs (its ``peak_memory_in_bytes`` is not used: on CPU it leaves temp out).
    None where the backend gives no analysis."""
    try:
        stats = compiled.memory_analysis()
    except NotImplementedError:
        return None
    if stats is None:
        return None
    out = {name: int(getattr(stats, f"{name}_size_in_bytes"))
           for name in ("temp", "argument", "output", "alias", "generated_code")}
    out["total"] = out["argument"] + out["output"] + out["temp"] - out["alias"]
    return out


def memory_cells(stats: dict | None) -> list[str]:
    """The MEMORY_FIELDS of :func:`memory_stats` in MiB, or "n/a" where there is no analysis."""
    if stats is None:
        return ["n/a"] * len(MEMORY_FIELDS)
    return [f"{stats[name] / MIB:.1f}" for name in MEMORY_FIELDS]


def abstract_split(mechanism: str, n: int, size: int) -> SplitArrays:
    """The shapes and dtypes of a split of ``n`` mazes of ``size`` x ``size`` (as
    :func:`jgppn.train.training.split_arrays` makes them), without any data."""
    o = get_mechanism(mechanism).num_orientations
    maps = jax.ShapeDtypeStruct((n, o, size, size), jnp.uint8)
    return SplitArrays(jax.ShapeDtypeStruct((n, size, size), jnp.uint8), maps, maps,
                       jax.ShapeDtypeStruct((n, o, size, size), jnp.int32))


def memory_estimate(config: TrainConfig, size: int) -> dict:
    """XLA's memory figures (see :func:`memory_stats`) of one training batch and one
    evaluation batch of ``config`` on ``size`` x ``size`` mazes, compiled for this backend on
    abstract shapes: nothing runs. The training program is an epoch of one batch of
    ``config.batch_size`` mazes and a one-maze validation pass; the evaluation program one
    batch of ``config.eval_batch_size`` mazes."""
    mech = config.planner.mechanism
    train = abstract_split(mech, config.batch_size, size)
    data = TrainData(train, abstract_split(mech, 1, size), abstract_split(mech, 1, size))
    hparams = check_hparams(HParams())
    state = jax.eval_shape(lambda key, sample: init_state(config, key, hparams, sample),
                           jax.random.key(0), train)
    epoch = jit_run_epoch.lower(config, state, hparams, data).compile()
    test = abstract_split(mech, config.eval_batch_size, size)
    evaluate = jit_evaluate.lower(config, state.params, test).compile()
    return {"train": memory_stats(epoch), "eval": memory_stats(evaluate)}


def bench(config: TrainConfig, data, batches: int, repeats: int,
          on_batches: BatchProgress | None = None) -> dict:
    """Mazes/s and compile seconds of an epoch and of evaluation, and their matmul FLOPs.
    ``on_batches``: the epoch compiled with this sink, started (display off) before each
    epoch and closed after it, as the drivers do."""
    batch_size = config.batch_size
    hparams = check_hparams(HParams())
    state = jit_init_state(config, jax.random.key(0), hparams, data.train)
    flops_train = matmul_flops(run_epoch, config, state, hparams, data, static_argnums=(0,))
    flops_eval = matmul_flops(evaluate_params, config, state.params, data.test,
                              static_argnums=(0,))

    tic = time.perf_counter()
    epoch = jit_run_epoch.lower(config, state, hparams, data, on_batches=on_batches).compile()
    compile_train = time.perf_counter() - tic
    tic = time.perf_counter()
    evaluate = jit_evaluate.lower(config, state.params, data.test).compile()
    compile_eval = time.perf_counter() - tic

    holder = [state]

    def one_epoch():
        if on_batches is None:
            holder[0], metrics = epoch(holder[0], hparams, data)
            return metrics
        on_batches.start(batches, batches * batch_size, "bench", disable=True)
        holder[0], metrics = jax.block_until_ready(epoch(holder[0], hparams, data))
        on_batches.close()
        return metrics

    one_epoch()
    train_wall, train_cpu = timed(one_epoch, repeats)
    evaluate(holder[0].params, data.test)
    eval_wall, eval_cpu = timed(lambda: evaluate(holder[0].params, data.test), repeats)
    n_train, n_eval = batches * batch_size, data.test.mazes.shape[0]
    return {"train": n_train / train_wall, "train_cpu": n_train / train_cpu,
            "eval": n_eval / eval_wall, "eval_cpu": n_eval / eval_cpu,
            "compile_train": compile_train, "compile_eval": compile_eval,
            "flops_train": flops_train / n_train, "flops_eval": flops_eval / n_eval,
            "mem_train": memory_stats(epoch), "mem_eval": memory_stats(evaluate)}


MEMORY_HEAD = [f"{program} {name.replace('_', ' ')} MiB" for program in ("train", "eval")
               for name in MEMORY_FIELDS]


def print_memory_table(rows: list[tuple[str, dict]]) -> None:
    """One line per (label, {"train": stats, "eval": stats}) with :data:`MEMORY_HEAD`."""
    head = ["model"] + MEMORY_HEAD
    print("| " + " | ".join(head) + " |\n|---|" + "---:|" * (len(head) - 1))
    for label, mem in rows:
        cells = memory_cells(mem["train"]) + memory_cells(mem["eval"])
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)


def planner_of(name: str, args) -> PlannerConfig:
    """The ``--models`` variant ``name`` with the command line's --k/--f/--l-h/--remat/--impl."""
    p = VARIANTS[name][0]
    changes = {key: getattr(args, key) for key in ("k", "f", "l_h", "remat", "impl")
               if getattr(args, key) is not None}
    return dataclasses.replace(p, **changes)


def label_of(name: str, p: PlannerConfig) -> str:
    text = f"{name} K={p.k} F={p.f}"
    text += f" l_h={p.l_h}" if p.l_h != PlannerConfig.l_h else ""
    text += f" impl {p.impl}" if p.impl != PlannerConfig.impl else ""
    if p.remat:
        text += f" remat {p.remat}" + (f" (={segment_length(p.remat, p.k)})" if p.remat < 0
                                       else "")
    return text


def memory_only(args, names) -> int:
    """The --memory-only mode: XLA's memory figures of each row, remat off and on."""
    size = 15 if args.size is None else args.size
    remat_on = -1 if not args.remat else args.remat
    micro = 1 << 30 if args.micro_batch is None else args.micro_batch
    print(f"jax {jax.__version__}, backend {jax.default_backend()}: XLA's memory analysis of "
          f"programs compiled for this backend on abstract shapes (nothing runs); on CPU an "
          f"estimate of a GPU's figures, which differ a little. {size}x{size} NEWS mazes, "
          f"training batch {args.batch_size} (+ a 1-maze validation pass), evaluation batch "
          f"{args.batch_size}; total = argument + output + temp - aliased bytes. impl 'auto' "
          f"compiles here as {impl_for_backend('auto')!r} (a GPU runs "
          f"{impl_for_backend('auto', 'gpu')!r}: --impl to choose).")
    rows = []
    for name in names:
        for remat in (0, remat_on):
            p = dataclasses.replace(planner_of(name, args), remat=remat)
            config = TrainConfig(planner=p, batch_size=args.batch_size,
                                 eval_batch_size=args.batch_size, micro_batch=micro)
            label = (f"{label_of(name, p)} micro "
                     f"{micro_batch_size(config, args.batch_size, size)}")
            rows.append((label, memory_estimate(config, size)))
    print_memory_table(rows)
    return 0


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
    parser.add_argument("--remat", type=int, default=None,
                        help="every variant's PlannerConfig.remat (0 off, n, -1: round(sqrt K))")
    parser.add_argument("--k", type=int, default=None, help="override every variant's K")
    parser.add_argument("--f", type=int, default=None, help="override every variant's F")
    parser.add_argument("--l-h", type=int, default=None, help="override every variant's l_h")
    parser.add_argument("--impl", default=None,
                        help="every variant's PlannerConfig.impl (auto: custom on CPU, conv on "
                             "GPU; --memory-only --impl conv on CPU estimates a GPU's program)")
    parser.add_argument("--size", type=int, default=None, help="maze size (default 15)")
    parser.add_argument("--memory-only", action="store_true",
                        help="compile on abstract shapes and print XLA's memory figures, "
                             "remat off and on, without running or building data")
    parser.add_argument("--progress", action="store_true",
                        help="compile the epochs with the in-epoch progress callback (a sink "
                             "that displays nothing): rows time its cost")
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
    try:
        if args.remat is not None:
            check_remat(args.remat)
        for name in names:
            planner_of(name, args)
    except ValueError as err:
        parser.error(str(err))
    if args.size is not None and args.size < MIN_SIZE:
        parser.error(f"--size must be >= {MIN_SIZE}, got {args.size}")
    if args.memory_only:
        return memory_only(args, names)
    size = 15 if args.size is None else args.size

    dataset = build_dataset(0, "news", size, args.batches * args.batch_size, args.batch_size,
                            args.eval_mazes, progress=False)
    data = prepare_data(dataset)
    print(f"jax {jax.__version__} on {CORES} CPU cores ({jax.default_backend()}); "
          f"{size}x{size} NEWS, "
          f"batch {args.batch_size}, {args.batches} batches + {args.batch_size} validation "
          f"mazes per epoch, eval on {args.eval_mazes} mazes; load average "
          f"{os.getloadavg()[0]:.1f} at start")
    head = ["model", "train mazes/s", "[cpu]", "eval mazes/s", "[cpu]", "compile epoch s",
            "compile eval s", "matmul GFLOP/s", "bound train", "bound eval"]
    print("| " + " | ".join(head) + " |\n|---|" + "---:|" * (len(head) - 1), flush=True)
    memory_rows = []
    sink = BatchProgress() if args.progress else None
    for name in names:
        p, micro = planner_of(name, args), VARIANTS[name][1]
        micro = micro if args.micro_batch is None else args.micro_batch
        config = TrainConfig(planner=p, batch_size=args.batch_size,
                             eval_batch_size=args.batch_size, micro_batch=micro)
        gflops = matmul_gflops(args.repeats)
        r = bench(config, data, args.batches, args.repeats, sink)
        label = f"{label_of(name, p)} micro {micro_batch_size(config, args.batch_size, size)}"
        label += " progress" if sink is not None else ""
        memory_rows.append((label, {"train": r["mem_train"], "eval": r["mem_eval"]}))
        print(f"| {label} | {r['train']:.1f} | {r['train_cpu']:.1f} | {r['eval']:.1f} | "
              f"{r['eval_cpu']:.1f} | {r['compile_train']:.1f} | {r['compile_eval']:.1f} | "
              f"{gflops:.0f} | {gflops * 1e9 / r['flops_train']:.1f} | "
              f"{gflops * 1e9 / r['flops_eval']:.1f} |",
              flush=True)
    print(f"\nXLA's memory analysis of the compiled programs ({jax.default_backend()}): the "
          f"epoch ('train') and the evaluation ('eval')")
    print_memory_table(memory_rows)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
