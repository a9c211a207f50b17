"""%Opt and %Suc of a policy, exactly as the original implementation defines them.

For each maze the policy (an action at every state) is followed from every free state with no
step limit; a state is *successful* if that path reaches the goal and *optimal* if its length
equals the optimal distance. Fractions are over free cells x orientations. As in the original,
a free state with no path to the goal counts as optimal (sentinel equals sentinel) but not as
successful, so an oracle scores 100 %Opt and slightly under 100 %Suc; ``reachable_only=True``
gives the corrected variant, whose denominators count only states with a path.

SPL (success weighted by path length, Anderson et al. 2018, as DiffPlan reports it) is the
mean over *eligible* states of ``S * l / max(p, l)``: ``l`` the optimal distance, ``p`` the
length of the policy's path, ``S`` 1 if that path reaches the goal (else 0). Eligible states
are free states with a path to the goal that are not goal states; a goal state is a state the
goal map marks (the metric's absorbing states), which are exactly the states at optimal
distance 0, so ``0 < l < sentinel``. For differential drive a state is (orientation, y, x)
and only the goal's own orientation is a goal state. SPL ignores ``reachable_only`` (it only
ever counts states with a path). A maze with no eligible state scores 1.0 (nothing to fail
at), so the oracle scores exactly 1.0 on every maze and the value is never NaN.

The policy's path lengths come from pointer doubling over the policy's successor graph: a
fixed ``ceil(log2(O*S*S))`` rounds of gathers, no while loop, exact.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.worlds.mechanisms import Mechanism, get_mechanism
from jgppn.worlds.planning import check_shapes, optimal_distances_unchecked, unreachable_distance


class PolicyMetrics(NamedTuple):
    """Per-maze fractions in [0, 1], each float32 [N]: %Opt, %Suc and SPL (module doc)."""

    optimal: jax.Array
    success: jax.Array
    spl: jax.Array


def _successor_tables(mechanism: Mechanism, size: int):
    """Static int32 tables [A, O, S, S]: the flat state index each move leads to when not
    blocked, and the flat cell index it needs free (-1 for off-grid, i.e. always blocked)."""
    num_o = mechanism.num_orientations
    y, x = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    targets, cells = [], []
    for row in mechanism.moves:
        t_row, c_row = [], []
        for dy, dx, next_o in row:
            ty, tx = y + dy, x + dx
            inside = (ty >= 0) & (ty < size) & (tx >= 0) & (tx < size)
            t_row.append(np.where(inside, next_o * size * size + ty * size + tx, -1))
            c_row.append(np.where(inside, ty * size + tx, -1))
        targets.append(np.stack(t_row))
        cells.append(np.stack(c_row))
    shape = (mechanism.num_actions, num_o, size, size)
    return (np.stack(targets).reshape(shape).astype(np.int32),
            np.stack(cells).reshape(shape).astype(np.int32))


def _policy_distances_one(mechanism, maze, goal_map, actions):
    """Path length to the goal following ``actions`` [O, S, S] from every state, or the
    sentinel where the path never arrives. int32 [O, S, S]."""
    num_o, size = goal_map.shape[0], goal_map.shape[-1]
    num_states = num_o * size * size
    big = unreachable_distance(num_o, size)
    targets, cells = _successor_tables(mechanism, size)
    state = jnp.arange(num_states, dtype=jnp.int32)

    chosen = actions.reshape(1, num_states).astype(jnp.int32)
    target = jnp.take_along_axis(jnp.asarray(targets).reshape(-1, num_states), chosen, 0)[0]
    cell = jnp.take_along_axis(jnp.asarray(cells).reshape(-1, num_states), chosen, 0)[0]
    free = maze.reshape(-1) > 0
    open_move = (cell >= 0) & free[jnp.maximum(cell, 0)]
    goal = goal_map.reshape(-1) > 0
    # The goal absorbs at no cost; a blocked move is a self-loop that never arrives.
    nxt = jnp.where(goal, state, jnp.where(open_move, target, state))
    cost = jnp.where(goal, 0, 1).astype(jnp.int32)
    for _ in range(max(1, math.ceil(math.log2(num_states)))):
        cost = jnp.minimum(cost + cost[nxt], big)
        nxt = nxt[nxt]
    distance = jnp.where(goal[nxt], cost, big)
    return distance.reshape(num_o, size, size)


@partial(jax.jit, static_argnames="mechanism")
def policy_distances_unchecked(mechanism: Mechanism, mazes, goal_maps, actions):
    """:func:`policy_distances` without its input checks (a :class:`Mechanism`, jit-compiled;
    callable inside other jitted code): int32 [N, O, S, S]."""
    return jax.vmap(lambda m, g, a: _policy_distances_one(mechanism, m, g, a))(
        mazes, goal_maps, actions)


def _check_actions(mechanism: Mechanism, goal_maps, actions):
    if tuple(actions.shape) != tuple(goal_maps.shape):
        raise ValueError(f"actions must have the goal maps' shape {tuple(goal_maps.shape)} "
                         f"[N, O, S, S], got {tuple(actions.shape)}")
    if not jnp.issubdtype(actions.dtype, jnp.integer):
        raise ValueError(f"actions must be integers in [0, {mechanism.num_actions}), "
                         f"got dtype {actions.dtype}")


def policy_distances(mechanism: str | Mechanism, mazes, goal_maps, actions) -> jax.Array:
    """Exact path length to the goal when following ``actions`` int [N, O, S, S] from every
    state; the sentinel :func:`~jgppn.worlds.planning.unreachable_distance` where it never arrives
    (loops, blocked moves) and at walls' own paths into nowhere. int32 [N, O, S, S]."""
    mech = get_mechanism(mechanism)
    mazes, goal_maps, actions = (jnp.asarray(a) for a in (mazes, goal_maps, actions))
    check_shapes(mech, mazes, goal_maps)
    _check_actions(mech, goal_maps, actions)
    return policy_distances_unchecked(mech, mazes, goal_maps, actions)


def metrics_from_distances(mazes, optimal, achieved, reachable_only: bool = False):
    """%Opt, %Suc and SPL fractions [N] from optimal and policy distances [N, O, S, S]
    (the sentinel where there is no path); SPL as the module doc defines it."""
    num_o, size = optimal.shape[-3], optimal.shape[-1]
    big = unreachable_distance(num_o, size)
    free = jnp.broadcast_to((mazes > 0)[:, None], optimal.shape)
    counted = free & (optimal < big) if reachable_only else free
    total = jnp.maximum(counted.sum(axis=(1, 2, 3)), 1).astype(jnp.float32)
    is_optimal = counted & (achieved == optimal)
    is_success = counted & (achieved < big)
    return PolicyMetrics(is_optimal.sum(axis=(1, 2, 3)) / total,
                         is_success.sum(axis=(1, 2, 3)) / total,
                         spl_from_distances(mazes, optimal, achieved))


def spl_from_distances(mazes, optimal, achieved):
    """Per-maze SPL float32 [N] from optimal and policy distances int [N, O, S, S]: the mean
    of ``S * l / max(p, l)`` over free states with ``0 < l < sentinel``; 1.0 where a maze has
    no such state."""
    num_o, size = optimal.shape[-3], optimal.shape[-1]
    big = unreachable_distance(num_o, size)
    eligible = (mazes > 0)[:, None] & (optimal > 0) & (optimal < big)
    success = eligible & (achieved < big)
    ell = optimal.astype(jnp.float32)
    ratio = ell / jnp.maximum(jnp.maximum(achieved, optimal), 1).astype(jnp.float32)
    summed = jnp.where(success, ratio, 0.0).sum(axis=(1, 2, 3))
    count = eligible.sum(axis=(1, 2, 3))
    return jnp.where(count > 0, summed / jnp.maximum(count, 1), 1.0).astype(jnp.float32)


@partial(jax.jit, static_argnames=("mechanism", "reachable_only"))
def _policy_metrics(mechanism, mazes, goal_maps, actions, distances, reachable_only):
    achieved = policy_distances_unchecked(mechanism, mazes, goal_maps, actions)
    return metrics_from_distances(mazes, distances, achieved, reachable_only)


def policy_metrics(mechanism: str | Mechanism, mazes, goal_maps, actions, *,
                   distances=None, reachable_only: bool = False) -> PolicyMetrics:
    """Per-maze %Opt, %Suc and SPL (fractions, each float32 [N]) of the policy ``actions``.

    ``actions`` int [N, O, S, S] gives the action at every state (e.g. the argmax of a
    planner's logits, :func:`actions_from_logits`). ``distances`` may pass precomputed
    optimal distances to skip that search. Average over mazes with a plain mean.
    ``reachable_only`` changes %Opt and %Suc only (SPL always counts states with a path).
    """
    mech = get_mechanism(mechanism)
    mazes, goal_maps, actions = (jnp.asarray(a) for a in (mazes, goal_maps, actions))
    check_shapes(mech, mazes, goal_maps)
    _check_actions(mech, goal_maps, actions)
    if distances is None:
        distances = optimal_distances_unchecked(mech, mazes, goal_maps)
    return _policy_metrics(mech, mazes, goal_maps, actions, distances, reachable_only)


def actions_from_logits(logits: jax.Array) -> jax.Array:
    """Greedy policy: argmax over the action axis, [N, A, O, S, S] -> int32 [N, O, S, S]."""
    return jnp.argmax(logits, axis=1).astype(jnp.int32)
