"""Maze generation as pure, jit-compiled functions of a PRNG key.

A maze is an ``S x S`` 0/1 grid (1 = free, 0 = wall) that includes its border. Rooms sit at
odd indices; a depth-first search (the recursive backtracker) from room (1, 1) carves a
spanning tree between them; then a decimation probability ``d`` is drawn per maze and every
interior cell is freed with probability ``d``. Finally one goal is drawn: a cell ``(y, x)``
uniform on ``[1, S-2]^2`` other than (1, 1), forced free, and an orientation uniform over the
mechanism's orientations.

Even sizes keep the original implementation's behaviour: rooms then also sit on the last
row and column (index ``S-1``), so an even maze has no wall border on its bottom and right
side. Use an odd size to avoid it.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.worlds.mechanisms import Mechanism, get_mechanism

MIN_SIZE = 5

# Room-grid steps: up, down, left, right.
# A numpy constant, not a jnp array: a JAX array built at import time would become a tracer
# (and leak) when the first import of this module happens inside a traced function.
_ROOM_STEPS = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int32)


def check_size(size) -> int:
    """``size`` as an int, or a ValueError naming it."""
    if isinstance(size, bool) or not isinstance(size, int) or size < MIN_SIZE:
        raise ValueError(f"maze size must be an integer >= {MIN_SIZE}, got {size!r}")
    return size


def decimation_range(decimation) -> tuple[float, float]:
    """``(low, high)`` of the uniform decimation draw; a float means a fixed value."""
    if isinstance(decimation, int | float):
        low = high = float(decimation)
    else:
        try:
            low, high = (float(v) for v in decimation)
        except (TypeError, ValueError):
            raise ValueError("decimation must be a probability or a (low, high) pair, "
                             f"got {decimation!r}") from None
    if not 0.0 <= low <= high <= 1.0:
        raise ValueError(f"decimation must satisfy 0 <= low <= high <= 1, got {decimation!r}")
    return low, high


def _num_dfs_steps(size: int) -> int:
    return 2 * (size // 2) ** 2 - 1


def perfect_maze(key: jax.Array, size: int) -> jax.Array:
    """A maze with no decimation: the DFS spanning tree over the rooms. uint8 [S, S].

    The DFS runs for exactly ``2n - 1`` steps (``n - 1`` pushes and ``n`` pops for ``n``
    rooms) in a ``fori_loop``, so a vmapped batch has no slowest member to wait for.
    """
    return _perfect_maze(jax.random.uniform(key, (_num_dfs_steps(size), 4)), size)


def _perfect_maze(draws: jax.Array, size: int) -> jax.Array:
    """:func:`perfect_maze` from its uniform draws [2n - 1, 4] (one per step and direction)."""
    rooms_per_side = size // 2
    num_rooms = rooms_per_side * rooms_per_side
    num_steps = draws.shape[0]

    room_yx = jnp.stack(jnp.divmod(jnp.arange(num_rooms), rooms_per_side), axis=-1)
    room_steps = jnp.asarray(_ROOM_STEPS)
    maze = jnp.zeros((size, size), jnp.uint8)
    maze = maze.at[2 * room_yx[:, 0] + 1, 2 * room_yx[:, 1] + 1].set(1)

    def step(i, carry):
        maze, stack, depth, visited = carry
        top = stack[jnp.maximum(depth - 1, 0)]
        top_yx = room_yx[top]
        nb_yx = top_yx[None, :] + room_steps  # [4, 2]
        inside = jnp.all((nb_yx >= 0) & (nb_yx < rooms_per_side), axis=-1)
        nb = jnp.clip(nb_yx[:, 0], 0, rooms_per_side - 1) * rooms_per_side + jnp.clip(
            nb_yx[:, 1], 0, rooms_per_side - 1)
        open_nb = inside & ~visited[nb] & (depth > 0)
        push = jnp.any(open_nb)
        choice = jnp.argmax(jnp.where(open_nb, draws[i], -1.0))
        new_room = nb[choice]
        # The wall cell between two rooms is the midpoint of their cells.
        wall_y = 2 * top_yx[0] + 1 + room_steps[choice, 0]
        wall_x = 2 * top_yx[1] + 1 + room_steps[choice, 1]
        maze = maze.at[wall_y, wall_x].max(push.astype(jnp.uint8))
        stack = stack.at[depth].set(jnp.where(push, new_room, stack[depth]))
        visited = visited.at[new_room].set(visited[new_room] | push)
        depth = jnp.where(push, depth + 1, jnp.maximum(depth - 1, 0))
        return maze, stack, depth, visited

    stack = jnp.zeros((num_rooms + 1,), jnp.int32)
    visited = jnp.zeros((num_rooms,), bool).at[0].set(True)
    carry = (maze, stack, jnp.int32(1), visited)
    maze, *_ = jax.lax.fori_loop(0, num_steps, step, carry)
    return maze


def decimate(key: jax.Array, maze: jax.Array, probability: jax.Array) -> jax.Array:
    """Free every interior cell of ``maze`` [S, S] with the given probability."""
    return _decimate(jax.random.uniform(key, maze.shape), maze, probability)


def _decimate(draws, maze, probability):
    size = maze.shape[-1]
    interior = jnp.zeros((size, size), bool).at[1:-1, 1:-1].set(True)
    freed = interior & (draws < probability)
    return jnp.maximum(maze, freed.astype(maze.dtype))


def sample_goal(key: jax.Array, size: int, num_orientations: int) -> jax.Array:
    """A goal ``(orientation, y, x)`` int32 [3]: ``y, x`` uniform on ``[1, S-2]``, not (1, 1)."""
    return _sample_goal(jax.random.uniform(key, (2,)), size, num_orientations)


def _sample_goal(draws, size, num_orientations):
    inner = size - 2
    # Index 0 of the interior in row-major order is (1, 1): skip it.
    index = 1 + jnp.minimum((draws[0] * (inner * inner - 1)).astype(jnp.int32),
                            inner * inner - 2)
    orientation = jnp.minimum((draws[1] * num_orientations).astype(jnp.int32),
                              num_orientations - 1)
    return jnp.stack([orientation, 1 + index // inner, 1 + index % inner]).astype(jnp.int32)


def goal_map(goal: jax.Array, size: int, num_orientations: int) -> jax.Array:
    """One-hot uint8 [O, S, S] of a goal ``(orientation, y, x)``."""
    return jnp.zeros((num_orientations, size, size), jnp.uint8).at[
        goal[0], goal[1], goal[2]].set(1)


def generate_maze(key: jax.Array, size: int, num_orientations: int,
                  decimation=(0.0, 1.0)) -> tuple[jax.Array, jax.Array]:
    """One maze uint8 [S, S] and its goal ``(orientation, y, x)`` int32 [3]."""
    low, high = decimation if isinstance(decimation, jax.Array) else decimation_range(
        decimation)
    # One draw of uniforms for everything: each random call compiles its own hash function.
    num_steps = _num_dfs_steps(size)
    draws = jax.random.uniform(key, (num_steps * 4 + size * size + 3,))
    dfs, cells = draws[:num_steps * 4], draws[num_steps * 4:-3]
    probability = low + (high - low) * draws[-3]
    maze = _perfect_maze(dfs.reshape(num_steps, 4), size)
    maze = _decimate(cells.reshape(size, size), maze, probability)
    goal = _sample_goal(draws[-2:], size, num_orientations)
    maze = maze.at[goal[1], goal[2]].set(1)
    return maze, goal


@partial(jax.jit, static_argnames=("num", "size", "num_orientations"))
def _generate(key, num, size, num_orientations, decimation):
    keys = jax.random.split(key, num)
    mazes, goals = jax.vmap(lambda k: generate_maze(k, size, num_orientations, decimation))(
        keys)
    maps = jax.vmap(lambda g: goal_map(g, size, num_orientations))(goals)
    return mazes, maps, goals


def generate_mazes_and_goals(key: jax.Array, num: int, size: int,
                             mechanism: str | Mechanism, decimation=(0.0, 1.0)):
    """Like :func:`generate_mazes`, also returning the goals ``(o, y, x)`` int32 [N, 3]."""
    mech = get_mechanism(mechanism)
    check_size(size)
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise ValueError(f"number of mazes must be a positive integer, got {num!r}")
    bounds = jnp.asarray(decimation_range(decimation), jnp.float32)
    return _generate(key, num, size, mech.num_orientations, bounds)


def generate_mazes(key: jax.Array, num: int, size: int, mechanism: str | Mechanism,
                   decimation=(0.0, 1.0)) -> tuple[jax.Array, jax.Array]:
    """``num`` mazes of ``size x size`` for ``mechanism``.

    ``decimation`` is a fixed probability ``d`` or a ``(low, high)`` range drawn uniformly per
    maze (default ``(0, 1)``, the paper's). Returns mazes uint8 [N, S, S] (1 = free) and goal
    maps uint8 [N, O, S, S] (one 1 each). Same key, same mazes.
    """
    mazes, maps, _ = generate_mazes_and_goals(key, num, size, mechanism, decimation)
    return mazes, maps
