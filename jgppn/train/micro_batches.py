"""Micro-batches: a batch processed as parts in turn, the same maths as one pass.

A batch's gradients are summed over micro-batches of :func:`micro_batch_size` mazes (each
part's loss carries its share of the whole batch's normalisation), so speed and memory change
and the update does not.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jgppn.train.settings import TrainConfig

# Floats (rows x cell width) of one micro-batch when ``micro_batch`` is automatic on CPU: about
# 6 MB, so a step's per-cell buffers stay in the L3 cache; never below 2 mazes (1-maze
# micro-batches slowed Hyper-VIN down). Measurements: experiments/bench/PERFORMANCE.md.
CPU_MICRO_BATCH_FLOATS = 1_500_000
MIN_AUTO_MICRO_BATCH = 2


def micro_batch_size(config: TrainConfig, batch: int, maze_size: int) -> int:
    """Mazes per forward/backward pass for batches of ``batch`` mazes: a divisor of ``batch``.

    ``config.micro_batch`` > 0 asks for that many (the largest divisor not above it); 0 is
    automatic: on CPU the largest divisor whose micro-batch holds at most
    :data:`CPU_MICRO_BATCH_FLOATS` floats of :attr:`PlannerConfig.cell_width` per cell (but
    at least :data:`MIN_AUTO_MICRO_BATCH` mazes where the batch allows), on accelerators the
    whole batch.
    """
    size = config.micro_batch
    if size == 0:
        if jax.default_backend() != "cpu":
            return batch
        size = max(MIN_AUTO_MICRO_BATCH,
                   CPU_MICRO_BATCH_FLOATS // (maze_size ** 2 * config.planner.cell_width))
    return max(d for d in range(1, min(size, batch) + 1) if batch % d == 0)


def split_micro_batches(batch, size: int):
    """A pytree of [B, ...] arrays -> [B/size, size, ...]: micro-batches for a scan or map."""
    return jax.tree.map(lambda a: a.reshape(-1, size, *a.shape[1:]), batch)


def merge_micro_batches(x):
    """[n, size, ...] per-micro-batch outputs -> [n·size, ...]."""
    return x.reshape(-1, *x.shape[2:])


def micro_batched_grads(grad_fn, params, batch, size: int):
    """``grad_fn(params, batch) -> ((loss, aux), grads)`` over ``batch`` ([B, ...] arrays) as
    micro-batches of ``size`` mazes in a ``lax.scan``: losses and gradients summed (so each
    part's loss must carry its share of the whole batch's normalisation), ``aux`` ([size,
    ...] per part) merged back to [B, ...]. One call of ``grad_fn`` when ``size`` is B.
    """
    if size == jax.tree.leaves(batch)[0].shape[0]:
        return grad_fn(params, batch)

    def accumulate(total, part):
        (loss, aux), grads = grad_fn(params, part)
        return jax.tree.map(jnp.add, total, (loss, grads)), aux

    zero = (jnp.float32(0), jax.tree.map(jnp.zeros_like, params))
    (loss, grads), aux = jax.lax.scan(accumulate, zero, split_micro_batches(batch, size))
    return (loss, jax.tree.map(merge_micro_batches, aux)), grads
