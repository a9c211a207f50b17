"""Exact planning against a plain-Python BFS; labels; the value-iteration baseline."""

import jax
import numpy as np
import pytest

import jgppn
from jgppn.worlds.mazes import generate_mazes_and_goals
from tests.reference import NUM_ACTIONS, bfs_distances, step

CASES = [(mech, size) for mech in ("news", "moore", "diffdrive") for size in (7, 8)]


def _mazes(mechanism, size, num=12, seed=0, decimation=(0.0, 1.0)):
    mazes, maps, goals = generate_mazes_and_goals(jax.random.key(seed), num, size, mechanism,
                                                  decimation)
    return np.asarray(mazes), np.asarray(maps), np.asarray(goals)


@pytest.mark.parametrize("mechanism,size", CASES)
def test_distances_equal_python_bfs(mechanism, size):
    mazes, maps, goals = _mazes(mechanism, size)
    dist = np.asarray(jgppn.optimal_distances(mechanism, mazes, maps))
    big = jgppn.unreachable_distance(maps.shape[1], size)
    assert dist.dtype == np.int32 and dist.shape == maps.shape
    for i in range(len(mazes)):
        expected = bfs_distances(mechanism, mazes[i], tuple(goals[i]))
        np.testing.assert_array_equal(dist[i], np.where(expected < 0, big, expected))


def test_distances_on_15x15_sparse_and_dense_mazes():
    for d in (0.0, 0.9):
        mazes, maps, goals = _mazes("news", 15, num=6, seed=3, decimation=d)
        dist = np.asarray(jgppn.optimal_distances("news", mazes, maps))
        for i in range(6):
            expected = bfs_distances("news", mazes[i], tuple(goals[i]))
            np.testing.assert_array_equal(dist[i], np.where(expected < 0, 225, expected))


def test_unreachable_states_get_the_sentinel():
    maze = np.zeros((7, 7), np.uint8)
    maze[1, 1:6] = 1
    maze[5, 1:6] = 1  # a second corridor that does not connect to the first
    goal_map = np.zeros((1, 1, 7, 7), np.uint8)
    goal_map[0, 0, 1, 5] = 1
    dist = np.asarray(jgppn.optimal_distances("news", maze[None], goal_map))[0, 0]
    np.testing.assert_array_equal(dist[1, 1:6], [4, 3, 2, 1, 0])
    assert np.all(dist[5, 1:6] == 49) and dist[0, 0] == 49


@pytest.mark.parametrize("mechanism,size", CASES[::2])
def test_action_mask_is_exactly_the_optimal_actions(mechanism, size):
    mazes, maps, goals = _mazes(mechanism, size, num=6, seed=1)
    mask = np.asarray(jgppn.optimal_action_mask(mechanism, mazes, maps))
    assert mask.shape == (6, NUM_ACTIONS[mechanism], *maps.shape[1:])
    for i in range(6):
        goal = tuple(goals[i])
        dist = bfs_distances(mechanism, mazes[i], goal)
        for state in zip(*np.nonzero(dist > 0), strict=True):
            nexts = [dist[step(mechanism, mazes[i], state, a)] for a in
                     range(NUM_ACTIONS[mechanism])]
            optimal = [n == dist[state] - 1 for n in nexts]
            assert list(mask[i][(slice(None), *state)]) == optimal


def test_labels_are_one_hot_optimal_and_break_ties_at_random():
    mazes, maps, _ = _mazes("news", 15, num=64, seed=2)
    mask = np.asarray(jgppn.optimal_action_mask("news", mazes, maps))
    labels = np.asarray(jgppn.optimal_labels(jax.random.key(0), "news", mazes, maps))
    again = np.asarray(jgppn.optimal_labels(jax.random.key(0), "news", mazes, maps))
    other = np.asarray(jgppn.optimal_labels(jax.random.key(1), "news", mazes, maps))
    assert labels.shape == (64, 4, 1, 15, 15)
    assert np.all(labels.sum(axis=1) == 1), "one-hot at every state, walls included"
    assert np.all(mask[labels.astype(bool)]), "the label is always among the optimal set"
    np.testing.assert_array_equal(labels, again)
    tied = mask.sum(axis=1) > 1
    changed = (labels != other).any(axis=1)
    assert changed[tied].mean() > 0.3 and not changed[~tied].any()
    # Among two tied actions each is picked about half of the time.
    pair = (mask.sum(axis=1) == 2) & mask[:, 0] & mask[:, 1]
    picked_first = labels[:, 0][pair].mean()
    assert 0.4 < picked_first < 0.6


@pytest.mark.parametrize("mechanism", ["news", "diffdrive"])
def test_value_iteration_with_enough_iterations_is_optimal(mechanism):
    mazes, maps, _ = _mazes(mechanism, 9, num=12, seed=4)
    actions = jgppn.value_iteration_actions(mechanism, mazes, maps, num_iterations=400)
    m = jgppn.policy_metrics(mechanism, mazes, maps, actions, reachable_only=True)
    np.testing.assert_allclose(np.asarray(m.optimal), 1.0)


def test_truncated_value_iteration_is_optimal_exactly_within_reach():
    mazes, maps, goals = _mazes("news", 15, num=8, seed=5, decimation=0.0)
    k = 5
    actions = np.asarray(jgppn.value_iteration_actions("news", mazes, maps, num_iterations=k))
    for i in range(8):
        dist = bfs_distances("news", mazes[i], tuple(goals[i]))
        for state in zip(*np.nonzero(dist > 0), strict=True):
            a = actions[i][state]
            lands = dist[step("news", mazes[i], state, a)]
            if dist[state] <= k + 1:
                assert lands == dist[state] - 1  # known values: greedy is optimal
            else:
                assert a == 0  # nothing known yet: every action ties, the first wins


def test_bad_shapes_are_named():
    mazes, maps, _ = _mazes("news", 7, num=2)
    with pytest.raises(ValueError, match=r"goal maps for diffdrive .* must have shape \(2, 4"):
        jgppn.optimal_distances("diffdrive", mazes, maps)
    with pytest.raises(ValueError, match=r"mazes must have shape \[N, S, S\]"):
        jgppn.optimal_distances("news", mazes[0], maps)
    with pytest.raises(ValueError, match="K >= 1 iterations, got 0"):
        jgppn.value_iteration_actions("news", mazes, maps, 0)


@pytest.mark.parametrize("mechanism,paper", [("news", 94.2), ("diffdrive", 85.1)])
def test_value_iteration_baseline_matches_the_paper(mechanism, paper):
    # The paper's appendix table: value iteration with K=20 on 15x15 test mazes. Agreement
    # checks the generator's maze distribution and the metric together.
    mazes, maps, _ = _mazes(mechanism, 15, num=1024, seed=11)
    actions = jgppn.value_iteration_actions(mechanism, mazes, maps, num_iterations=20)
    opt = 100 * float(np.asarray(jgppn.policy_metrics(mechanism, mazes, maps, actions)
                                 .optimal).mean())
    assert abs(opt - paper) < 1.5
