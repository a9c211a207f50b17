"""Rematerialisation (gradient checkpointing) of the planners' K-step recurrence.

``PlannerConfig.remat`` trades compute for memory in the training step. Differentiating a
``lax.scan`` keeps every step's residuals (GPPN's gates and cell state, VIN's q-maps) for the
backward pass, so memory grows as K · (residuals of one step). With ``remat = n`` the
recurrence runs as segments of n steps, each under :func:`jax.checkpoint`: the forward pass
keeps only the carry at each segment's start, and the backward pass re-runs one segment's
forward (keeping that segment's residuals) just before its adjoint. Memory becomes about
K/n carries + n steps' residuals (minimal at n ≈ √K), at the cost of one more forward pass.

Values of ``remat``: 0 off (the default); n ≥ 1 a segment of n steps; -1 a segment of
round(√K) steps. A segment longer than the recurrence is one segment (no saving, still
correct). When n does not divide the number of steps the last segment is shorter.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax

REMAT_SQRT = -1  # ``remat`` value meaning "segments of round(√K) steps"


def check_remat(remat) -> int:
    """``remat`` if valid (an int ≥ -1), else one ValueError naming the value."""
    if isinstance(remat, bool) or not isinstance(remat, int) or remat < REMAT_SQRT:
        raise ValueError(f"remat must be 0 (off), n >= 1 (checkpoint every n recurrent steps) "
                         f"or -1 (every round(sqrt(K)) steps), got {remat!r}")
    return remat


def segment_length(remat: int, k: int) -> int:
    """Steps per checkpointed segment for ``remat`` and K iterations (0: no checkpointing)."""
    check_remat(remat)
    return max(1, round(math.sqrt(k))) if remat == REMAT_SQRT else remat


def checkpointed_steps(run: Callable, carry, steps: int, segment: int):
    """The carry after ``steps`` ≥ 0 recurrent steps, checkpointed every ``segment`` steps.

    ``run(carry, n)`` must compute n ≥ 1 steps and return the new carry (same pytree, shapes
    and dtypes). ``segment`` 0: ``run(carry, steps)``, nothing checkpointed. Otherwise
    ``steps // segment`` segments of ``segment`` steps (a ``lax.scan`` over segments when
    there are several), then one segment of the remaining ``steps % segment``, each wrapped in
    :func:`jax.checkpoint`. The same maths as ``run(carry, steps)``: only what the backward
    pass stores, and recomputes, changes.
    """
    if steps == 0:
        return carry
    if segment == 0:
        return run(carry, steps)
    segment = min(segment, steps)
    full, rest = divmod(steps, segment)
    if full == 1:
        carry = jax.checkpoint(lambda c: run(c, segment))(carry)
    else:
        # prevent_cse=False inside a scan: the loop already keeps XLA from merging the
        # recomputation with the forward pass (jax.checkpoint's documentation).
        seg = jax.checkpoint(lambda c: run(c, segment), prevent_cse=False)
        carry, _ = jax.lax.scan(lambda c, _: (seg(c), None), carry, None, length=full)
    if rest:
        carry = jax.checkpoint(lambda c: run(c, rest))(carry)
    return carry
