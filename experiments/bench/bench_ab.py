"""Drift-free A/B timing of two GPPN implementations: ``python -m experiments.bench.bench_ab``.

Shared VMs drift by 10-30% within an hour, so two versions timed in separate runs can differ
by more than the change between them. This command loads two versions of GPPN into one
process and alternates their calls (A then B, then B then A, ...). It prints, for the forward
pass (evaluation) and for the gradient step (a batch as micro-batches in turn, as in
training), each version's median and best mazes/s, and the median of the per-round time
ratio B/A. It also prints the largest differences between the
two versions' logits and gradients, so that a rewrite that changes the maths shows up.

A version is a ``gppn.py`` (the model) and, where there is one beside it, a
``gppn_fused.py`` (its fast single-gate recurrence, which lived inside ``gppn.py`` until it
moved into a module of its own). A is ``--a PATH``, or ``--rev REV`` for the files at a git
revision (``git show``; revisions from before the move have ``gppn.py`` alone). B is
``--b PATH``, by default this checkout's ``jgppn/models/gppn.py``. Each file is imported as a
fresh module; a version's ``gppn.py`` gets its own ``gppn_fused.py`` where it imports
``jgppn.models.gppn_fused``, and every other import (``jgppn.models.common``, ...) comes from
this checkout. For example, ``python -m experiments.bench.bench_ab --rev HEAD~1`` times the last
commit's change.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench.bench_models import random_batch
from jgppn.train.training import cross_entropy

GPPN_FILE = os.path.join("jgppn", "models", "gppn.py")
FUSED_FILE = os.path.join("jgppn", "models", "gppn_fused.py")
FUSED_MODULE = "jgppn.models.gppn_fused"
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class ABError(ValueError):
    """A version that cannot be loaded or compared; the message names it."""


def fused_companion(path: str) -> str | None:
    """The ``gppn_fused.py`` beside the file ``path``, or None (a version from before the
    fast recurrence left ``gppn.py``)."""
    companion = os.path.join(os.path.dirname(os.path.abspath(path)),
                             os.path.basename(FUSED_FILE))
    return companion if os.path.isfile(companion) else None


def _import_file(path: str, name: str):
    """The file at ``path``, imported as a fresh module ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclass-based Flax modules look themselves up here
    try:
        spec.loader.exec_module(module)
    except Exception as err:  # an old file may import what this checkout no longer has
        raise ABError(f"{name}: importing {path!r} failed: {err!r}") from None
    return module


def load_gppn_module(path: str, name: str):
    """Import the file at ``path`` as module ``name``; it must define a ``GPPN`` class.

    When a ``gppn_fused.py`` lies beside it (:func:`fused_companion`), that file is imported
    first (as ``name + "_fused"``) and stands for ``jgppn.models.gppn_fused`` while ``path``
    runs its imports, so that the version's own fast recurrence is the one timed; this
    checkout's module of that name is put back afterwards.
    """
    if not os.path.isfile(path):
        raise ABError(f"{name}: no file {path!r}")
    companion = fused_companion(path)
    if companion is None:  # the old layout: the whole model in one file
        module = _import_file(path, name)
    else:
        # Import this checkout's planners first, so that none of them binds the version's file.
        checkout_fused = importlib.import_module(FUSED_MODULE)
        sys.modules[FUSED_MODULE] = _import_file(companion, f"{name}_fused")
        try:
            module = _import_file(path, name)
        finally:
            sys.modules[FUSED_MODULE] = checkout_fused
    if not hasattr(module, "GPPN"):
        raise ABError(f"{name}: {path!r} defines no GPPN class")
    return module


def _git_show(rev: str, path: str) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(["git", "show", f"{rev}:{path}"], cwd=REPO, capture_output=True,
                              text=True)
    except OSError as err:  # no git on this machine
        raise ABError(f"--rev {rev!r}: git show {rev}:{path} failed: {err}") from None


def file_at_revision(rev: str, directory: str) -> str:
    """``jgppn/models/gppn.py`` at git revision ``rev``, written into a new folder in
    ``directory`` together with ``gppn_fused.py`` where ``rev`` has one; -> its path."""
    done = _git_show(rev, GPPN_FILE)
    if done.returncode != 0:
        raise ABError(f"--rev {rev!r}: git show {rev}:{GPPN_FILE} failed: "
                      f"{done.stderr.strip()}")
    folder = os.path.join(directory, f"rev_{rev.replace('/', '_')}")
    os.makedirs(folder)
    path = os.path.join(folder, os.path.basename(GPPN_FILE))
    with open(path, "w") as out:
        out.write(done.stdout)
    # The revision exists (gppn.py was found), so a failure here means it has no gppn_fused.py.
    fused = _git_show(rev, FUSED_FILE)
    if fused.returncode == 0:
        with open(os.path.join(folder, os.path.basename(FUSED_FILE)), "w") as out:
            out.write(fused.stdout)
    return path


def make_passes(model, batch, micro: int):
    """Jitted (forward, gradient) of ``model`` over ``batch`` = (mazes, goals, labels),
    processed as micro-batches of ``micro`` mazes in turn."""
    mazes, goals, labels = batch
    n = mazes.shape[0] // micro

    def split(a):
        return a.reshape(n, micro, *a.shape[1:])

    def forward(params):
        logits = jax.lax.map(lambda x: model.apply({"params": params}, *x),
                             (split(mazes), split(goals)))
        return logits.reshape(mazes.shape[0], *logits.shape[2:])

    def loss(params, m, g, a):
        return cross_entropy(model.apply({"params": params}, m, g), a, m, False)

    def gradient(params):
        def body(total, x):
            return jax.tree.map(jnp.add, total, jax.value_and_grad(loss)(params, *x)), None

        zero = (jnp.float32(0), jax.tree.map(jnp.zeros_like, params))
        return jax.lax.scan(body, zero, (split(mazes), split(goals), split(labels)))[0]

    return jax.jit(forward), jax.jit(gradient)


def max_differences(passes, params) -> tuple[float, float]:
    """(max |logits A − B|, max over parameters of max |grad A − B| / max |grad A|)."""
    (fwd_a, grad_a), (fwd_b, grad_b) = passes
    logits = float(jnp.max(jnp.abs(fwd_a(params) - fwd_b(params))))
    ga, gb = grad_a(params)[1], grad_b(params)[1]
    grads = max(float(jnp.max(jnp.abs(a - b)) / max(float(jnp.max(jnp.abs(a))), 1e-30))
                for a, b in zip(jax.tree.leaves(ga), jax.tree.leaves(gb), strict=True))
    return logits, grads


def alternate(fns, params, rounds: int) -> np.ndarray:
    """Seconds [2, rounds] of ``fns[0]`` and ``fns[1]``, alternating which goes first."""
    times = np.zeros((2, rounds))
    for r in range(rounds):
        for i in ((0, 1) if r % 2 == 0 else (1, 0)):
            tic = time.perf_counter()
            jax.block_until_ready(fns[i](params))
            times[i, r] = time.perf_counter() - tic
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--rev", help="A is jgppn/models/gppn.py (and gppn_fused.py) at this "
                                     "git revision")
    which.add_argument("--a", help="A is this file (and the gppn_fused.py beside it)")
    parser.add_argument("--b", default=os.path.join(REPO, GPPN_FILE),
                        help="B is this file (and the gppn_fused.py beside it; default: this "
                             "checkout's gppn.py)")
    parser.add_argument("--k", type=int, default=20)
    parser.add_argument("--f", type=int, default=9)
    parser.add_argument("--l-h", type=int, default=150)
    parser.add_argument("--size", type=int, default=15, help="maze side")
    parser.add_argument("--batch", type=int, default=32, help="mazes per timed call")
    parser.add_argument("--micro", type=int, default=8, help="mazes per forward/backward pass")
    parser.add_argument("--rounds", type=int, default=10)
    args = parser.parse_args(argv)
    for name in ("k", "f", "l_h", "size", "batch", "micro", "rounds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.f % 2 == 0:
        parser.error(f"--f must be odd, got {args.f}")
    if args.batch % args.micro:
        parser.error(f"--micro {args.micro} must divide --batch {args.batch}")

    with tempfile.TemporaryDirectory() as scratch:
        try:
            path_a = args.a or file_at_revision(args.rev, scratch)
            modules = [load_gppn_module(path_a, "gppn_a"), load_gppn_module(args.b, "gppn_b")]
            fused = ["" if fused_companion(p) is None else " + gppn_fused.py"
                     for p in (path_a, args.b)]
        except ABError as err:
            parser.error(str(err))
    models = [m.GPPN(4, 1, k=args.k, f=args.f, l_h=args.l_h) for m in modules]
    batch = random_batch(np.random.default_rng(0), args.batch, args.size, 4, 1)
    params = models[0].init(jax.random.key(0), batch[0][:1], batch[1][:1])["params"]
    shapes_b = jax.eval_shape(models[1].init, jax.random.key(0), batch[0][:1], batch[1][:1])
    if jax.tree.structure(shapes_b["params"]) != jax.tree.structure(params):
        parser.error("A and B have different parameters; only implementations of the same "
                     "model can be compared")
    passes = [make_passes(model, batch, args.micro) for model in models]
    logits_diff, grads_diff = max_differences(passes, params)

    print(f"jax {jax.__version__} on {len(os.sched_getaffinity(0))} CPU cores "
          f"({jax.default_backend()}); GPPN K={args.k} F={args.f} l_h={args.l_h}, "
          f"{args.size}x{args.size} NEWS, {args.batch} mazes per call in micro-batches of "
          f"{args.micro}, {args.rounds} alternating rounds after compilation")
    print(f"A: {args.a or f'{GPPN_FILE} at {args.rev}'}{fused[0]}\n"
          f"B: {os.path.relpath(args.b)}{fused[1]}")
    print("| pass | A mazes/s median | A best | B mazes/s median | B best | B/A time, median |")
    print("|---|---:|---:|---:|---:|---:|")
    for label, index in (("forward", 0), ("gradient", 1)):
        times = alternate([p[index] for p in passes], params, args.rounds)
        rate = args.batch / times
        print(f"| {label} | {np.median(rate[0]):.1f} | {rate[0].max():.1f} | "
              f"{np.median(rate[1]):.1f} | {rate[1].max():.1f} | "
              f"{np.median(times[1] / times[0]):.3f} |")
    print(f"max |logits A - B| = {logits_diff:.3g}; "
          f"max relative gradient difference = {grads_diff:.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
