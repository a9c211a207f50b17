"""Maze generator properties: perfect mazes are spanning trees, decimation, goals, keys."""

import jax
import numpy as np
import pytest

import jgppn
from jgppn.worlds.mazes import generate_mazes_and_goals, perfect_maze
from tests.reference import room_graph_is_spanning_tree


@pytest.mark.parametrize("size", [5, 6, 9, 15, 28])
def test_dfs_gives_a_spanning_tree_of_rooms(size):
    keys = jax.random.split(jax.random.key(size), 40)
    trees = np.asarray(jax.vmap(lambda k: perfect_maze(k, size))(keys))
    for tree in trees:
        assert room_graph_is_spanning_tree(tree)
    assert len({t.tobytes() for t in trees}) > 30 or size < 7


def test_no_decimation_is_the_tree_plus_the_goal_cell():
    mazes, _, goals = generate_mazes_and_goals(jax.random.key(2), 50, 13, "news", 0.0)
    for maze, (_, y, x) in zip(np.asarray(mazes), np.asarray(goals), strict=True):
        tree = maze.copy()
        if not room_graph_is_spanning_tree(tree):
            tree[y, x] = 0  # the goal was forced free on a wall cell
        assert room_graph_is_spanning_tree(tree)


def test_perfect_mazes_are_trees_when_goal_is_a_room():
    # Goals on room cells change nothing, so the whole grid must be exactly the tree.
    mazes, _, goals = generate_mazes_and_goals(jax.random.key(1), 200, 11, "news", 0.0)
    on_room = (np.asarray(goals)[:, 1] % 2 == 1) & (np.asarray(goals)[:, 2] % 2 == 1)
    assert on_room.sum() > 20
    for maze in np.asarray(mazes)[on_room]:
        assert room_graph_is_spanning_tree(maze)


def test_odd_border_is_wall_and_even_size_keeps_original_open_edge():
    odd, _ = jgppn.generate_mazes(jax.random.key(0), 64, 15, "news")
    odd = np.asarray(odd)
    assert odd[:, 0].max() == odd[:, -1].max() == odd[:, :, 0].max() == odd[:, :, -1].max() == 0
    even, _ = jgppn.generate_mazes(jax.random.key(0), 64, 28, "news")
    even = np.asarray(even)
    assert even[:, 0].max() == 0 and even[:, :, 0].max() == 0
    # Rooms sit on index 27: the last row and column are largely free, as in the original.
    assert even[:, -1, 1::2].min() == 1 and even[:, :, -1].mean() > 0.45


def test_free_fraction_grows_with_decimation():
    fractions = []
    for d in (0.0, 0.25, 0.5, 0.75, 1.0):
        mazes, _ = jgppn.generate_mazes(jax.random.key(3), 128, 15, "news", decimation=d)
        fractions.append(float(np.asarray(mazes)[:, 1:-1, 1:-1].mean()))
    assert all(a < b for a, b in zip(fractions, fractions[1:], strict=False))
    assert fractions[-1] == 1.0
    # d = 0: 49 rooms + 48 corridors of 169 interior cells (+ a goal maybe freed).
    assert abs(fractions[0] - 97 / 169) < 0.01
    # Each wall cell is freed with probability d: E[free] = tree + d * (169 - 97).
    assert abs(fractions[2] - (97 + 0.5 * 72) / 169) < 0.02


def test_decimation_range_is_uniform_per_maze():
    mazes, _ = jgppn.generate_mazes(jax.random.key(4), 2000, 15, "news", decimation=(0.0, 1.0))
    interior = np.asarray(mazes)[:, 1:-1, 1:-1].mean(axis=(1, 2))
    estimated_d = (interior * 169 - 97) / 72
    assert abs(estimated_d.mean() - 0.5) < 0.03
    assert abs(np.quantile(estimated_d, 0.25) - 0.25) < 0.05


@pytest.mark.parametrize("mechanism,orientations", [("news", 1), ("moore", 1),
                                                    ("diffdrive", 4)])
def test_goals_follow_the_original_sampling(mechanism, orientations):
    size = 7
    mazes, maps, goals = generate_mazes_and_goals(jax.random.key(5), 4000, size, mechanism)
    mazes, maps, goals = (np.asarray(a) for a in (mazes, maps, goals))
    assert maps.shape == (4000, orientations, size, size) and maps.dtype == np.uint8
    assert np.all(maps.reshape(4000, -1).sum(axis=1) == 1)
    o, y, x = goals.T
    assert np.all(maps[np.arange(4000), o, y, x] == 1)
    assert np.all(mazes[np.arange(4000), y, x] == 1), "goal cell is forced free"
    assert y.min() == 1 and x.min() == 1 and y.max() == size - 2 and x.max() == size - 2
    assert not np.any((y == 1) & (x == 1)), "(1, 1) is never the goal"
    cells = np.bincount((y - 1) * (size - 2) + (x - 1), minlength=(size - 2) ** 2)
    assert cells[0] == 0 and cells[1:].min() > 4000 / 24 * 0.6
    assert set(np.unique(o)) == set(range(orientations))


def test_same_key_same_mazes_and_keys_differ():
    a = jgppn.generate_mazes(jax.random.key(7), 16, 15, "moore")
    b = jgppn.generate_mazes(jax.random.key(7), 16, 15, "moore")
    c = jgppn.generate_mazes(jax.random.key(8), 16, 15, "moore")
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert len({m.tobytes() for m in np.asarray(a[0])}) == 16


def test_generate_maze_is_vmappable_and_jittable():
    keys = jax.random.split(jax.random.key(0), 8)
    mazes, goals = jax.jit(jax.vmap(lambda k: jgppn.generate_maze(k, 9, 4)))(keys)
    assert mazes.shape == (8, 9, 9) and goals.shape == (8, 3)


@pytest.mark.parametrize("kwargs,match", [
    ({"size": 4}, "size must be an integer >= 5, got 4"),
    ({"size": 15.0}, "size must be an integer"),
    ({"num": 0}, "positive integer, got 0"),
    ({"mechanism": "hex"}, "unknown mechanism 'hex'"),
    ({"decimation": 1.5}, "decimation must satisfy"),
    ({"decimation": (0.8, 0.2)}, "decimation must satisfy"),
    ({"decimation": "lots"}, "decimation must be a probability"),
])
def test_bad_arguments_name_the_bad_value(kwargs, match):
    args = {"num": 2, "size": 9, "mechanism": "news", **kwargs}
    with pytest.raises(ValueError, match=match):
        jgppn.generate_mazes(jax.random.key(0), args.pop("num"), args.pop("size"),
                             args.pop("mechanism"), **args)
