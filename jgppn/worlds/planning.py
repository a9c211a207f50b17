"""Exact planning on maze worlds: shortest distances, optimal actions, value iteration.

Every action costs 1. Distances are to the goal state, from every state ``(o, y, x)``;
walls and states with no path to the goal get the sentinel :func:`unreachable_distance`
``= O * S * S`` (the original implementation's), larger than any real distance.

Shapes: mazes [N, S, S] (1 = free), goal maps [N, O, S, S] (one 1 each),
distances [N, O, S, S], per-action maps [N, A, O, S, S].
"""

from __future__ import annotations

import functools
import math
from functools import partial

import jax
import jax.numpy as jnp

from jgppn.worlds.mechanisms import Mechanism, get_mechanism

# Relaxation sweeps between two convergence checks of the while loop.
_SWEEPS_PER_CHECK = 4
# Mazes solved together by one while loop (see optimal_distances_unchecked).
_CHUNK = 64


def unreachable_distance(num_orientations: int, size: int) -> int:
    """The sentinel distance of walls and of states with no path to the goal."""
    return num_orientations * size * size


def shift(grid: jax.Array, dy: int, dx: int, fill) -> jax.Array:
    """``out[..., y, x] = grid[..., y + dy, x + dx]``, ``fill`` where that is off the grid."""
    if dy == 0 and dx == 0:
        return grid
    size_y, size_x = grid.shape[-2:]
    pad = [(0, 0)] * (grid.ndim - 2) + [(1, 1), (1, 1)]
    padded = jnp.pad(grid, pad, constant_values=fill)
    return padded[..., 1 + dy:1 + dy + size_y, 1 + dx:1 + dx + size_x]


def successor_values(mechanism: Mechanism, values: jax.Array, free: jax.Array) -> jax.Array:
    """The value of the state each action leads to: [..., O, S, S] -> [..., A, O, S, S].

    ``free`` is bool [..., S, S]. A blocked move (wall or off-grid target) leaves the agent in
    place, so it reads the state's own value.
    """
    per_action = []
    for row in mechanism.moves:
        per_orientation = []
        for o, (dy, dx, next_o) in enumerate(row):
            moved = shift(values[..., next_o, :, :], dy, dx, 0)
            if dy or dx:
                moved = jnp.where(shift(free, dy, dx, False), moved, values[..., o, :, :])
            per_orientation.append(moved)
        per_action.append(jnp.stack(per_orientation, axis=-3))
    return jnp.stack(per_action, axis=-4)


def _relax(mechanism, distances, free_states, goal, big):
    """One Bellman sweep ``d = min(d, 1 + min_a d[next(s, a)])``, walls kept at ``big``."""
    best_next = successor_values(mechanism, distances, free_states[..., 0, :, :]).min(axis=-4)
    relaxed = jnp.minimum(distances, jnp.minimum(best_next + 1, big))
    return jnp.where(goal, 0, jnp.where(free_states, relaxed, big))


def _initial_distances(mazes, goal_maps):
    num_orientations, size = goal_maps.shape[-3], goal_maps.shape[-1]
    big = unreachable_distance(num_orientations, size)
    goal = goal_maps > 0
    free_states = jnp.broadcast_to((mazes > 0)[..., None, :, :], goal.shape)
    return jnp.where(goal, 0, big).astype(jnp.int32), free_states, goal, big


def _shift_batch_minor(grid, dy, dx, fill):
    """:func:`shift` for grids laid out [..., S, S, N] (mazes on the fastest axis)."""
    if dy == 0 and dx == 0:
        return grid
    size = grid.shape[-2]
    pad = [(0, 0)] * (grid.ndim - 3) + [(1, 1), (1, 1), (0, 0)]
    padded = jnp.pad(grid, pad, constant_values=fill)
    return padded[..., 1 + dy:1 + dy + size, 1 + dx:1 + dx + size, :]


def _distances_to_convergence(mechanism, mazes, goal_maps):
    """Bellman sweeps until nothing changes, for one chunk of mazes.

    The mazes sit on the last (fastest) axis, so every shift moves whole rows of mazes and
    vectorises; the open-move masks are loop invariants computed once.
    """
    num_o, size = goal_maps.shape[1], goal_maps.shape[-1]
    big = unreachable_distance(num_o, size)
    free = jnp.moveaxis(mazes > 0, 0, -1)  # [S, S, N]
    goal = jnp.moveaxis(goal_maps > 0, 0, -1)  # [O, S, S, N]
    free_states = jnp.broadcast_to(free[None], goal.shape)
    steps = {(dy, dx) for row in mechanism.moves for dy, dx, _ in row if dy or dx}
    open_move = {step: _shift_batch_minor(free, *step, False) for step in steps}

    def sweep(d):
        best = []
        for o in range(num_o):
            values = []
            for row in mechanism.moves:
                dy, dx, next_o = row[o]
                v = _shift_batch_minor(d[next_o], dy, dx, big)
                # A blocked move stays put, which never shortens a distance: skip it.
                values.append(jnp.where(open_move[(dy, dx)], v, big) if dy or dx else v)
            best.append(functools.reduce(jnp.minimum, values))
        relaxed = jnp.minimum(d, jnp.minimum(jnp.stack(best) + 1, big))
        return jnp.where(goal, 0, jnp.where(free_states, relaxed, big))

    def body(carry):
        d, _ = carry
        new = d
        for _ in range(_SWEEPS_PER_CHECK):
            new = sweep(new)
        return new, jnp.any(new != d)

    start = jnp.where(goal, 0, big).astype(jnp.int32)
    distances, _ = jax.lax.while_loop(lambda c: c[1], body, (start, jnp.bool_(True)))
    return jnp.moveaxis(distances, -1, 0)


@partial(jax.jit, static_argnames="mechanism")
def optimal_distances_unchecked(mechanism: Mechanism, mazes, goal_maps):
    """:func:`optimal_distances` without its input checks (a :class:`Mechanism`, jit-compiled;
    callable inside other jitted code): int32 [N, O, S, S], in chunks of similar mazes.

    A while loop over a batch runs as long as its slowest maze needs (its longest path), so
    mazes are sorted by free-cell count (a good proxy for path length: sparse mazes have long
    paths) and solved in chunks, each stopping on its own.
    """
    num = mazes.shape[0]
    chunk = min(_CHUNK, num)
    padded = -(-num // chunk) * chunk
    order = jnp.argsort(mazes.reshape(num, -1).sum(axis=1))
    order = jnp.concatenate([order, jnp.broadcast_to(order[-1:], (padded - num,))])
    chunks_m = mazes[order].reshape(padded // chunk, chunk, *mazes.shape[1:])
    chunks_g = goal_maps[order].reshape(padded // chunk, chunk, *goal_maps.shape[1:])
    solved = jax.lax.map(lambda mg: _distances_to_convergence(mechanism, *mg),
                         (chunks_m, chunks_g)).reshape(padded, *goal_maps.shape[1:])
    return jnp.zeros(goal_maps.shape, jnp.int32).at[order[:num]].set(solved[:num])


def check_shapes(mechanism: Mechanism, mazes, goal_maps) -> None:
    """A ValueError unless mazes are [N, S, S] and goal maps [N, O, S, S] for ``mechanism``."""
    if mazes.ndim != 3 or mazes.shape[-1] != mazes.shape[-2]:
        raise ValueError(f"mazes must have shape [N, S, S], got {tuple(mazes.shape)}")
    expected = (mazes.shape[0], mechanism.num_orientations, *mazes.shape[1:])
    if tuple(goal_maps.shape) != expected:
        raise ValueError(f"goal maps for {mechanism.name} mazes {tuple(mazes.shape)} must have "
                         f"shape {expected}, got {tuple(goal_maps.shape)}")


def optimal_distances(mechanism: str | Mechanism, mazes, goal_maps) -> jax.Array:
    """Exact shortest distances to the goal, int32 [N, O, S, S].

    Min-plus relaxation run to convergence in a ``lax.while_loop`` (equal to Dijkstra for
    unit costs). Walls and states with no path get :func:`unreachable_distance`.
    """
    mech = get_mechanism(mechanism)
    mazes, goal_maps = jnp.asarray(mazes), jnp.asarray(goal_maps)
    check_shapes(mech, mazes, goal_maps)
    return optimal_distances_unchecked(mech, mazes, goal_maps)


@partial(jax.jit, static_argnames="mechanism")
def _optimal_action_mask(mechanism, mazes, goal_maps, distances):
    succ = successor_values(mechanism, distances, mazes > 0)
    return succ == succ.min(axis=-4, keepdims=True)


def optimal_action_mask(mechanism: str | Mechanism, mazes, goal_maps,
                        distances=None) -> jax.Array:
    """Multi-hot bool [N, A, O, S, S]: the actions whose next state is nearest the goal.

    At a free state with a path these are exactly the optimal actions. At the goal, a blocked
    move (staying) is best; at walls and states with no path every action ties.
    """
    mech = get_mechanism(mechanism)
    mazes, goal_maps = jnp.asarray(mazes), jnp.asarray(goal_maps)
    if distances is None:
        distances = optimal_distances(mech, mazes, goal_maps)
    return _optimal_action_mask(mech, mazes, goal_maps, distances)


def random_tie_break(key: jax.Array, mask: jax.Array) -> jax.Array:
    """Index of a uniformly chosen True entry along axis -4: [..., A, O, S, S] -> int32.

    One uniform draw per state picks the j-th True entry, j uniform on [0, count): random
    numbers are the cost here, and this needs A times fewer than noise on every entry.
    Where no entry is True, the first index is returned.
    """
    state_shape = mask.shape[:-4] + mask.shape[-3:]
    # A flat draw, reshaped: threefry over a many-dimensional shape compiles far slower.
    u = jax.random.uniform(key, (math.prod(state_shape),)).reshape(state_shape)
    count = mask.sum(axis=-4)
    j = jnp.minimum((u * count).astype(jnp.int32), jnp.maximum(count - 1, 0))
    rank = jnp.cumsum(mask, axis=-4) - 1  # rank of each True entry among the True ones
    chosen = mask & (rank == j[..., None, :, :, :])
    return jnp.argmax(chosen, axis=-4).astype(jnp.int32)


@partial(jax.jit, static_argnames="mechanism")
def _actions_from_distances(key, mechanism, mazes, goal_maps, distances):
    return random_tie_break(key, _optimal_action_mask(mechanism, mazes, goal_maps, distances))


def optimal_actions(key: jax.Array, mechanism: str | Mechanism, mazes, goal_maps) -> jax.Array:
    """Training labels as action indices, int32 [N, O, S, S]: uniform among the optimal set."""
    mech = get_mechanism(mechanism)
    mazes, goal_maps = jnp.asarray(mazes), jnp.asarray(goal_maps)
    check_shapes(mech, mazes, goal_maps)
    # Two compiled programs rather than one nesting the other: each is compiled once and
    # shared with optimal_distances / optimal_action_mask callers.
    distances = optimal_distances_unchecked(mech, mazes, goal_maps)
    return _actions_from_distances(key, mech, mazes, goal_maps, distances)


def actions_to_one_hot(actions: jax.Array, num_actions: int) -> jax.Array:
    """int [N, O, S, S] -> one-hot uint8 [N, A, O, S, S]."""
    return jnp.moveaxis(jax.nn.one_hot(actions, num_actions, dtype=jnp.uint8), -1, -4)


def optimal_labels(key: jax.Array, mechanism: str | Mechanism, mazes, goal_maps) -> jax.Array:
    """One-hot training labels uint8 [N, A, O, S, S], ties among optimal actions broken at random.

    This is the original's label convention; walls get a label too (all actions tie there).
    """
    mech = get_mechanism(mechanism)
    return actions_to_one_hot(optimal_actions(key, mech, mazes, goal_maps), mech.num_actions)


@partial(jax.jit, static_argnames=("mechanism", "num_iterations"))
def _value_iteration_actions(mechanism, mazes, goal_maps, num_iterations):
    distances, free_states, goal, big = _initial_distances(mazes, goal_maps)
    distances = jax.lax.fori_loop(
        0, num_iterations, lambda _, d: _relax(mechanism, d, free_states, goal, big), distances)
    succ = successor_values(mechanism, distances, mazes > 0)
    return jnp.argmin(succ, axis=-4).astype(jnp.int32)


def value_iteration_actions(mechanism: str | Mechanism, mazes, goal_maps,
                            num_iterations: int) -> jax.Array:
    """The paper's "Value Iteration" baseline: greedy policy of K-step value iteration.

    Starting from 0 at the goal and "unknown" (the sentinel) elsewhere, ``num_iterations``
    Bellman sweeps give exact values within K steps of the goal; the policy takes, at every
    state, the action with the best next-state value, ties to the first action (as an argmax
    of logits would). Returns int32 [N, O, S, S].
    """
    mech = get_mechanism(mechanism)
    if isinstance(num_iterations, bool) or not isinstance(num_iterations, int) or (
            num_iterations < 1):
        raise ValueError(f"value iteration needs K >= 1 iterations, got {num_iterations!r}")
    mazes, goal_maps = jnp.asarray(mazes), jnp.asarray(goal_maps)
    check_shapes(mech, mazes, goal_maps)
    return _value_iteration_actions(mech, mazes, goal_maps, num_iterations)
