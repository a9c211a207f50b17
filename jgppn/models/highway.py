"""The adaptive highway loss (DT-VIN, Wang et al. 2025): a loss term on intermediate layers,
accumulated inside the planners' recurrences.

Layer n of a planner is the policy its n-th recurrent map gives through the planner's own
(shared) readout: VIN, Hyper-VIN and DT-VIN read the q-map built from v^n (the last layer,
n = K, is the planner's output), GPPN reads h^n. For labels y (the optimal action per state)
and shortest-path lengths l per state, the term of a batch is

    H = Σ_{n ∈ {J, 2J, ..} , n ≤ K}  Σ_{states s with l(s) ≤ n}  CE(logits^n(s), y(s))

(a sum, not a mean; :mod:`jgppn.train.training` normalises it). A state enters layer n's term only
once n is deep enough for its path length, and only every J-th layer is scored.

:func:`highway_steps` runs a recurrence with that sum carried through ``lax.scan`` next to
the recurrent state (one float32 and the layer index), so no layer's logits are kept: the
scan runs over blocks of J updates and only a block's last layer is read out, inside
``jax.checkpoint`` (its backward pass recomputes the readout from the layer's carry). The
memory is the recurrence's plus one carry per scored layer (with ``remat``, checkpointed as
the plain recurrence).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jgppn.models.remat import checkpointed_steps

# The planners whose modules take ``highway=`` (the others refuse ``highway_loss``).
HIGHWAY_MODELS = ("vin", "gppn", "hypervin", "dtvin")

# The length of a state that never enters any layer's term (unreachable states, walls).
NEVER = 2 ** 31 - 1


class Highway(NamedTuple):
    """What a planner's highway path needs (``apply(..., highway=Highway(...))``).

    - ``actions``: int [B,O,S,S], the label of every state (an action index < A);
    - ``lengths``: int [B,O,S,S], the shortest-path length of every state (steps to the goal,
      0 at the goal); a state enters layer n's term when ``lengths <= n``, so give states
      that must never enter (unreachable ones, walls) :data:`NEVER`;
    - ``every``: J ≥ 1, the interval between scored layers (a Python int: static).
    """

    actions: jax.Array
    lengths: jax.Array
    every: int = 10


def check_every(every) -> int:
    """``every`` (J) if it is an int ≥ 1, else one ValueError naming the value."""
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"highway interval must be an integer >= 1, got {every!r}")
    return every


def layer_term(logits: jax.Array, highway: Highway, layer) -> jax.Array:
    """float32 []: Σ over the states with ``lengths <= layer`` of the cross-entropy of
    ``logits`` [B,A,O,S,S] against ``actions`` (``layer`` an int or int32 [])."""
    log_probs = jax.nn.log_softmax(logits.astype(jnp.float32), axis=1)
    picked = jnp.take_along_axis(log_probs, highway.actions[:, None].astype(jnp.int32),
                                 axis=1)[:, 0]
    return -jnp.sum(jnp.where(highway.lengths <= layer, picked, 0.0))


def highway_steps(step: Callable, logits_of: Callable, carry, steps: int, first_layer: int,
                  highway: Highway, segment: int = 0, unroll: int = 1):
    """``steps`` ≥ 0 updates ``carry = step(carry)`` from layer ``first_layer``'s carry, and the
    highway sum over the layers ``first_layer .. first_layer + steps`` that are multiples of J.

    ``logits_of(carry)`` is a layer's readout, [B,A,O,S,S]. Returns ``(carry, H)``, H float32
    []. The layers run as (static lengths, no ``lax.cond``): the plain updates up to the first
    scored layer and its term; a ``lax.scan`` over blocks of J updates, each ending in a scored
    layer whose term is added to the sum in the scan's carry; the plain updates after the last
    scored layer. A term runs under ``jax.checkpoint``: its backward pass recomputes the
    readout from the layer's carry, so no layer's logits (nor their softmax) are kept.
    ``segment``
    (:func:`~jgppn.models.remat.checkpointed_steps`, 0: none): the plain runs are checkpointed
    every ``segment`` updates and the blocks every ``max(1, round(segment / J))`` blocks.
    """
    every = check_every(highway.every)
    total = (layer_term(logits_of(carry), highway, first_layer) if first_layer % every == 0
             else jnp.float32(0.0))
    last = first_layer + steps
    first_scored = (first_layer // every + 1) * every
    if first_scored > last:
        return checkpointed_steps(_plain(step, unroll), carry, steps, segment), total
    blocks = (last - first_scored) // every + 1
    term = jax.checkpoint(lambda c, n: layer_term(logits_of(c), highway, n))
    run_plain = _plain(step, unroll)

    def run_blocks(state, m):
        def block(state, _):
            c, n, acc = state
            c, n = run_plain(c, every), n + every
            return (c, n, acc + term(c, n)), None

        return jax.lax.scan(block, state, None, length=m)[0]

    carry = checkpointed_steps(run_plain, carry, first_scored - first_layer, segment)
    total = total + term(carry, first_scored)
    block_segment = max(1, round(segment / every)) if segment else 0
    carry, _, total = checkpointed_steps(
        run_blocks, (carry, jnp.int32(first_scored), total), blocks - 1, block_segment)
    rest = last - (first_scored + (blocks - 1) * every)
    return checkpointed_steps(run_plain, carry, rest, segment), total


def _plain(step: Callable, unroll: int) -> Callable:
    """``run(carry, n)``: n ≥ 1 updates ``carry = step(carry)`` as one ``lax.scan``."""
    def run(carry, n):
        return jax.lax.scan(lambda c, _: (step(c), None), carry, None, length=n,
                            unroll=unroll)[0]

    return run


def scored_layers(k: int, every: int) -> int:
    """How many of the layers 1..K are scored (multiples of J): ``K // J``."""
    return k // check_every(every)
