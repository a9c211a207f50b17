"""Throughput of vmapped sweeps: ``python -m experiments.bench.bench_sweep [--quick]``.

For 1, 4, 8 and 16 (``--runs``) GPPN and VIN seeds at the paper's settings
(15x15 NEWS, batch 32, l_h 150; GPPN K=20 F=9, VIN K=20 F=5, l_q 600), times the sweep's own
compiled epoch program (:func:`jgppn.sweeps.sweep.programs`: training over ``--batches`` batches,
then the validation pass over 32 mazes) after compilation, and prints a markdown table:
training mazes/s summed over the runs, per run, the summed rate over the single run's rate
(1.0 = N runs cost exactly N single runs; above 1, stacking gains; below, it loses), and
compile seconds. Each N > 1 is measured with both within-device strategies of
:mod:`jgppn.sweeps.sweep`: ``vmap`` (all runs in one wide program) and ``map`` (``lax.map``, one run
after another inside the same program: the sweep's CPU default), and against ``loop``: the
single-run program called N times in a row, the fair baseline on a loaded machine (it runs
as long as the N-run variants, so it sees the same load; the single run alone is short and
more often lands in a quiet moment).

Timing: ``--repeats`` interleaved rounds (every variant once per round, so that load from
other processes hits all of them alike), best round per variant, ``block_until_ready``. On a
shared CPU other processes steal cores: the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np
from jax.sharding import PartitionSpec as P

from jgppn.models import PlannerConfig
from jgppn.sweeps.sweep import AXIS, global_arrays, programs, run_mesh, stack_hparams, to_host
from jgppn.train.training import HParams, TrainConfig, prepare_data
from jgppn.worlds.data import build_dataset

PAPER = {"gppn": dict(k=20, f=9, l_h=150, l_q=600), "vin": dict(k=20, f=5, l_h=150, l_q=600)}
QUICK = {"gppn": dict(k=10, f=5, l_h=32, l_q=64), "vin": dict(k=10, f=3, l_h=32, l_q=64)}


def prepare(config: TrainConfig, data, runs: int, chunk, mesh):
    """(call, compile seconds): ``call()`` runs one epoch of ``runs`` stacked runs."""
    progs = programs(config, mesh, chunk)
    seeds = np.arange(runs, dtype=np.int32)
    hp = stack_hparams(HParams(), runs)
    arrays = global_arrays(to_host(data), mesh, P())
    run_args = global_arrays((seeds, hp), mesh, P(AXIS))
    state = progs.init(run_args, arrays)
    start = time.perf_counter()
    epoch = progs.epoch.lower((state, run_args[1]), arrays).compile()
    compile_seconds = time.perf_counter() - start
    return (lambda: jax.block_until_ready(epoch((state, run_args[1]), arrays))), compile_seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench.bench_sweep",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="small planners (K=10, l_h=32, l_q=64) instead of the paper's")
    parser.add_argument("--models", default="gppn,vin")
    parser.add_argument("--runs", default="1,4,8,16", help="comma list of run counts")
    parser.add_argument("--strategies", default="vmap,map", help="vmap and/or map")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--batches", type=int, default=1, help="training batches per epoch")
    parser.add_argument("--size", type=int, default=15)
    parser.add_argument("--repeats", type=int, default=2,
                        help="interleaved timing rounds (best of them is reported)")
    args = parser.parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    counts = [int(v) for v in args.runs.split(",")]
    strategies = [s.strip() for s in args.strategies.split(",")]
    for s in strategies:
        if s not in ("vmap", "map"):
            parser.error(f"--strategies: unknown strategy {s!r} (vmap, map)")
    settings = QUICK if args.quick else PAPER
    mesh = run_mesh()
    n_train = args.batch * args.batches
    dataset = build_dataset(0, "news", args.size, n_train, 32, 32, progress=False)
    data = prepare_data(dataset)
    print(f"jax {jax.__version__} on {mesh.size} x {jax.devices()[0].device_kind}; "
          f"{args.size}x{args.size} NEWS, batch {args.batch}, {args.batches} training "
          f"batch(es) + 32 validation mazes per epoch; load average before: "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    head = ["model", "runs", "strategy", "mazes/s summed", "mazes/s per run",
            "summed / single-run mazes/s", "speed vs N single runs in a row", "compile s"]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head), flush=True)
    for model in models:
        s = settings[model]
        planner = PlannerConfig(model=model, mechanism="news", **s)
        config = TrainConfig(planner=planner, epochs=1, batch_size=args.batch,
                             eval_batch_size=32)
        label = f"{model.upper()} K={s['k']} F={s['f']}"
        variants = [(runs, strategy) for runs in counts
                    for strategy in (["single"] if runs == 1 else strategies)]
        calls, compiles, best = {}, {}, {}
        for runs, strategy in variants:
            chunk = None if strategy in ("vmap", "single") else 1
            calls[runs, strategy], compiles[runs, strategy] = prepare(config, data, runs, chunk,
                                                                      mesh)
        if (1, "single") in calls:  # baseline of the same length: N single runs in a row
            for runs in counts:
                if runs > 1:
                    one = calls[1, "single"]
                    calls[runs, "loop"] = lambda n=runs, one=one: [one() for _ in range(n)]
                    compiles[runs, "loop"] = 0.0
        for _ in range(args.repeats):  # interleaved rounds: load changes hit every variant
            for variant, call in calls.items():
                tic = time.perf_counter()
                call()
                best[variant] = min(best.get(variant, float("inf")), time.perf_counter() - tic)
        single = n_train / best[1, "single"] if (1, "single") in best else None
        for runs, strategy in sorted(calls, key=lambda v: (v[0], v[1] != "loop")):
            rate = runs * n_train / best[runs, strategy]
            ratio = f"{rate / single:.2f}" if single else "-"
            vs_loop = (f"{best[runs, 'loop'] / best[runs, strategy]:.2f}"
                       if (runs, "loop") in best else "-")
            line = (f"| {label} | {runs} | {strategy} | {rate:.1f} | {rate / runs:.1f} | "
                    f"{ratio} | {vs_loop} | {compiles[runs, strategy]:.1f} |")
            print(line, flush=True)
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
