"""Throughput of the planners on this machine: ``python -m experiments.bench.bench_models``.

Prints, per variant, the train-step rate (forward + backward + clipped RMSprop update,
cross-entropy against integer labels over all B·O·S·S states), the eval (forward) rate in
mazes/s, and the compile seconds of the train step. Random 0/1 mazes and random labels; every
rate is measured after compilation with ``block_until_ready`` (best of several repeats, since
these shared CPUs are noisy).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jgppn.models import PlannerConfig, make_planner

Variant = tuple[str, object]  # (label, module)
CORES = len(os.sched_getaffinity(0))


def make_optimizer() -> optax.GradientTransformation:
    """The paper's optimiser: clip to global norm 40, then PyTorch-style RMSprop."""
    return optax.chain(optax.clip_by_global_norm(40.0),
                       optax.rmsprop(1e-3, decay=0.99, eps=1e-6, eps_in_sqrt=False))


def make_steps(model, optimizer):
    """Jitted (train_step, eval_step) for ``model``."""

    def loss_fn(params, mazes, goals, labels):
        logits = model.apply({"params": params}, mazes, goals)  # [B,A,O,S,S]
        logp = jax.nn.log_softmax(logits, axis=1)
        return -jnp.take_along_axis(logp, labels[:, None], axis=1).mean()

    def train_step(params, opt_state, mazes, goals, labels):
        loss, grads = jax.value_and_grad(loss_fn)(params, mazes, goals, labels)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    def eval_step(params, mazes, goals):
        return model.apply({"params": params}, mazes, goals).argmax(axis=1)

    return jax.jit(train_step, donate_argnums=(0, 1)), jax.jit(eval_step)


def random_batch(rng: np.random.Generator, batch: int, size: int, a: int, o: int):
    """Random 0/1 mazes [B,S,S], one-hot goal maps [B,O,S,S] and labels [B,O,S,S] in [0, A)."""
    mazes = (rng.random((batch, size, size)) < 0.6).astype(np.float32)
    goals = np.zeros((batch, o, size, size), np.float32)
    idx = rng.integers(0, [o, size, size], size=(batch, 3))
    goals[np.arange(batch), idx[:, 0], idx[:, 1], idx[:, 2]] = 1.0
    labels = rng.integers(0, a, size=(batch, o, size, size)).astype(np.int32)
    return jnp.asarray(mazes), jnp.asarray(goals), jnp.asarray(labels)


def rate(fn, batch: int, iters: int, repeats: int) -> tuple[float, float]:
    """Best mazes/s over ``repeats`` timings of ``iters`` calls of ``fn``: (by wall clock,
    by process CPU time spread over all cores). The second estimates the rate on an idle
    machine when other processes share the cores (it counts only this process's work)."""
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(iters):
            out = fn()
        jax.block_until_ready(out)
        best_wall = min(best_wall, (time.perf_counter() - wall) / iters)
        best_cpu = min(best_cpu, (time.process_time() - cpu) / iters / CORES)
    return batch / best_wall, batch / best_cpu


def bench(model, a: int, o: int, batch: int, size: int, iters: int, repeats: int) -> dict:
    """Train/eval mazes/s and compile seconds of one module."""
    rng = np.random.default_rng(0)
    mazes, goals, labels = random_batch(rng, batch, size, a, o)
    params = model.init(jax.random.key(0), mazes, goals)["params"]
    optimizer = make_optimizer()
    opt_state = optimizer.init(params)
    train_step, eval_step = make_steps(model, optimizer)

    start = time.perf_counter()
    train_c = train_step.lower(params, opt_state, mazes, goals, labels).compile()
    compile_s = time.perf_counter() - start
    eval_c = eval_step.lower(params, mazes, goals).compile()

    state = [params, opt_state]

    def one_train():
        state[0], state[1], loss = train_c(state[0], state[1], mazes, goals, labels)
        return loss

    one_train()
    train, train_cpu = rate(one_train, batch, iters, repeats)
    evaluate, eval_cpu = rate(lambda: eval_c(state[0], mazes, goals), batch, 2 * iters, repeats)
    return {"train": train, "eval": evaluate, "train_cpu": train_cpu, "eval_cpu": eval_cpu,
            "compile": compile_s}


# The alternatives timed beside each default: (label suffix, PlannerConfig changes).
ALTERNATIVES = (("bf16", {"dtype": "bfloat16"}), ("unroll=2", {"unroll": 2}),
                ("autodiff backward", {"impl": "autodiff"}),
                ("lax.conv recurrence", {"impl": "conv"}))


# SymPlan's 2D-navigation settings (K 30, F 3 at 15x15; l_h 150, l_q 40, D4), for the five
# planners of its table; ``--which symplan`` also prints each step time as a ratio to GPPN's.
SYMPLAN_SETTINGS = dict(mechanism="news", k=30, f=3, l_h=150, l_q=40)
SYMPLAN_PLANNERS = ("gppn", "vin", "convgppn", "symvin", "symgppn")  # GPPN first: the ratios


def symplan_variants() -> list[Variant]:
    """The five planners of SymPlan's table at its settings (SymVIN and SymGPPN over D4)."""
    return [(f"{name} K=30 F=3", make_planner(PlannerConfig(model=name, **SYMPLAN_SETTINGS)))
            for name in SYMPLAN_PLANNERS]


def variants(which: str) -> list[Variant]:
    """The configurations to time: each default, then the alternatives that were tried
    (:data:`ALTERNATIVES`; "lax.conv recurrence" is ``impl="conv"``, whose stem and policy are
    the same patch matmuls as the default's); ``"symplan"``: :func:`symplan_variants`."""
    if which == "symplan":
        return symplan_variants()
    out: list[Variant] = []
    for name, config in (("gppn", PlannerConfig(model="gppn", k=20, f=9)),
                         ("vin", PlannerConfig(model="vin", k=20, f=5))):
        label = name.upper()
        if which in ("all", name, "main"):
            out.append((f"{label} K={config.k} F={config.f} (default)", make_planner(config)))
        if which in ("all", name):
            out += [(f"{label} {suffix}", make_planner(dataclasses.replace(config, **changes)))
                    for suffix, changes in ALTERNATIVES]
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--which", default="all", choices=["all", "main", "gppn", "vin", "symplan"])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--size", type=int, default=15)
    parser.add_argument("--iters", type=int, default=3, help="steps per timing")
    parser.add_argument("--repeats", type=int, default=3, help="timings per variant (best kept)")
    args = parser.parse_args(argv)

    widths = "l_h 150, l_q 40, K 30, F 3" if args.which == "symplan" else "l_h 150, l_q 600"
    print(f"jax {jax.__version__} on {CORES} CPU cores; batch {args.batch}, "
          f"{args.size}x{args.size} NEWS, {widths}; load average "
          f"{os.getloadavg()[0]:.1f} at start")
    print("mazes/s by wall clock, and [by this process's CPU time / cores] (the idle-machine "
          "estimate when the cores are shared)")
    print(f"{'variant':<26} {'train':>7} {'[cpu]':>7} {'eval':>7} {'[cpu]':>7} {'compile s':>10}"
          + (f" {'step/GPPN':>10}" if args.which == "symplan" else ""))
    gppn_rate = None
    for label, model in variants(args.which):
        r = bench(model, 4, 1, args.batch, args.size, args.iters, args.repeats)
        ratio = ""
        if args.which == "symplan":
            gppn_rate = r["train"] if label.startswith("gppn") else gppn_rate
            ratio = f" {gppn_rate / r['train']:>10.2f}" if gppn_rate else f" {'':>10}"
        print(f"{label:<26} {r['train']:>7.1f} {r['train_cpu']:>7.1f} {r['eval']:>7.1f} "
              f"{r['eval_cpu']:>7.1f} {r['compile']:>10.1f}{ratio}", flush=True)


if __name__ == "__main__":
    main()
