"""%Opt / %Suc / SPL against explicit Python rollouts of random and perturbed-oracle policies."""

import jax
import numpy as np
import pytest

import jgppn
from jgppn.worlds.mazes import generate_mazes_and_goals
from tests.reference import NUM_ACTIONS, rollout_distance, rollout_metrics, rollout_spl


def _setup(mechanism, size, num, seed):
    mazes, maps, goals = generate_mazes_and_goals(jax.random.key(seed), num, size, mechanism)
    return np.asarray(mazes), np.asarray(maps), np.asarray(goals)


def _policies(mechanism, mazes, maps, seed):
    """A random policy and the oracle with a fifth of its states perturbed."""
    key = jax.random.key(seed)
    num_a = NUM_ACTIONS[mechanism]
    rng = np.random.default_rng(seed)
    random = rng.integers(0, num_a, size=maps.shape)
    oracle = np.asarray(jgppn.optimal_actions(key, mechanism, mazes, maps))
    flip = rng.random(maps.shape) < 0.2
    perturbed = np.where(flip, rng.integers(0, num_a, size=maps.shape), oracle)
    return {"random": random, "perturbed": perturbed, "oracle": oracle}


@pytest.mark.parametrize("mechanism,size", [("news", 7), ("moore", 8), ("diffdrive", 7),
                                            ("news", 10)])
@pytest.mark.parametrize("reachable_only", [False, True])
def test_metrics_equal_python_rollouts(mechanism, size, reachable_only):
    mazes, maps, goals = _setup(mechanism, size, 10, seed=size)
    for name, actions in _policies(mechanism, mazes, maps, seed=1).items():
        got = jgppn.policy_metrics(mechanism, mazes, maps, actions,
                                   reachable_only=reachable_only)
        for i in range(len(mazes)):
            opt, suc = rollout_metrics(mechanism, mazes[i], tuple(goals[i]), actions[i],
                                       reachable_only=reachable_only)
            assert float(got.optimal[i]) == pytest.approx(opt, abs=1e-6), name
            assert float(got.success[i]) == pytest.approx(suc, abs=1e-6), name


def test_policy_distances_equal_rollouts():
    mazes, maps, goals = _setup("diffdrive", 8, 6, seed=9)
    actions = _policies("diffdrive", mazes, maps, seed=2)["perturbed"]
    got = np.asarray(jgppn.policy_distances("diffdrive", mazes, maps, actions))
    for i in range(6):
        for state in zip(*np.nonzero(np.broadcast_to(mazes[i] > 0, maps.shape[1:])),
                         strict=True):
            expected = rollout_distance("diffdrive", mazes[i], tuple(goals[i]), actions[i],
                                        state)
            assert got[i][state] == (expected if expected >= 0 else 4 * 8 * 8)


def test_oracle_scores_100_percent_optimal():
    mazes, maps, _ = _setup("news", 15, 64, seed=3)
    oracle = jgppn.optimal_actions(jax.random.key(0), "news", mazes, maps)
    m = jgppn.policy_metrics("news", mazes, maps, oracle)
    np.testing.assert_allclose(np.asarray(m.optimal), 1.0)
    assert np.asarray(m.success).mean() > 0.99  # states with no path are not successes
    corrected = jgppn.policy_metrics("news", mazes, maps, oracle, reachable_only=True)
    np.testing.assert_allclose(np.asarray(corrected.success), 1.0)


def test_quirk_unreachable_free_states_count_as_optimal_not_successful():
    maze = np.zeros((7, 7), np.uint8)
    maze[1, 1:6] = 1
    maze[5, 1:6] = 1  # 5 free cells with no path to the goal
    maps = np.zeros((1, 1, 7, 7), np.uint8)
    maps[0, 0, 1, 5] = 1
    east = np.full((1, 1, 7, 7), 1)  # action E: the top corridor walks into the goal
    m = jgppn.policy_metrics("news", maze[None], maps, east)
    assert float(m.optimal[0]) == pytest.approx(1.0)
    assert float(m.success[0]) == pytest.approx(0.5)
    fixed = jgppn.policy_metrics("news", maze[None], maps, east, reachable_only=True)
    assert float(fixed.optimal[0]) == float(fixed.success[0]) == pytest.approx(1.0)


def test_actions_from_logits_is_argmax_over_actions():
    logits = np.random.default_rng(0).normal(size=(3, 8, 1, 5, 5))
    actions = np.asarray(jgppn.actions_from_logits(logits))
    np.testing.assert_array_equal(actions, logits.argmax(axis=1))


def test_bad_actions_are_named():
    mazes, maps, _ = _setup("news", 7, 2, seed=0)
    with pytest.raises(ValueError, match=r"actions must have the goal maps' shape"):
        jgppn.policy_metrics("news", mazes, maps, np.zeros((2, 7, 7), int))
    with pytest.raises(ValueError, match="actions must be integers"):
        jgppn.policy_metrics("news", mazes, maps, np.zeros(maps.shape, float))


@pytest.mark.parametrize("mechanism,size", [("news", 7), ("moore", 8), ("diffdrive", 7),
                                            ("news", 10)])
def test_spl_equals_python_rollouts(mechanism, size):
    mazes, maps, goals = _setup(mechanism, size, 8, seed=20 + size)
    policies = _policies(mechanism, mazes, maps, seed=3)
    rng = np.random.default_rng(4)  # near-optimal: the oracle with 5% of its states changed
    flip = rng.random(maps.shape) < 0.05
    policies["near"] = np.where(flip, rng.integers(0, NUM_ACTIONS[mechanism], maps.shape),
                                policies["oracle"])
    policies["vi3"] = np.asarray(jgppn.value_iteration_actions(mechanism, mazes, maps, 3))
    partial_credit = 0
    for name, actions in policies.items():
        got = np.asarray(jgppn.policy_metrics(mechanism, mazes, maps, actions).spl)
        assert got.dtype == np.float32 and got.shape == (len(mazes),)
        for i in range(len(mazes)):
            expected = rollout_spl(mechanism, mazes[i], tuple(goals[i]), actions[i])
            assert float(got[i]) == pytest.approx(expected, abs=1e-6), (name, i)
            partial_credit += name != "oracle" and 0 < expected < 1
    assert partial_credit > 0  # some detours and failures were scored, not just 0s and 1s


@pytest.mark.parametrize("mechanism", ["news", "moore", "diffdrive"])
def test_oracle_spl_is_exactly_one(mechanism):
    mazes, maps, _ = _setup(mechanism, 15, 32, seed=5)
    oracle = jgppn.optimal_actions(jax.random.key(1), mechanism, mazes, maps)
    m = jgppn.policy_metrics(mechanism, mazes, maps, oracle)
    np.testing.assert_array_equal(np.asarray(m.spl), np.ones(32, np.float32))
    fixed = jgppn.policy_metrics(mechanism, mazes, maps, oracle, reachable_only=True)
    np.testing.assert_array_equal(np.asarray(fixed.spl), np.asarray(m.spl))


def test_spl_of_a_hand_made_news_maze():
    """Corridor (1,1)..(1,5), goal (1,5), a bypass (2,2)-(2,3) and a dead end (3,3); (5,5)
    has no path. The policy detours through the bypass and stalls in the dead end:
    (1,1) 4/6, (1,2) 3/5, (3,3) 0 (walks into a wall), the other four states 1."""
    maze = np.zeros((7, 7), np.uint8)
    maze[1, 1:6] = 1
    maze[2, 2:4] = 1
    maze[3, 3] = maze[5, 5] = 1
    maps = np.zeros((1, 1, 7, 7), np.uint8)
    maps[0, 0, 1, 5] = 1
    n, e, s = 0, 1, 3
    actions = np.full((1, 1, 7, 7), e)
    actions[0, 0, 1, 2] = s
    actions[0, 0, 2, 3] = n
    actions[0, 0, 3, 3] = s
    m = jgppn.policy_metrics("news", maze[None], maps, actions)
    assert float(m.spl[0]) == pytest.approx((4 / 6 + 3 / 5 + 0 + 4) / 7, abs=1e-6)
    assert rollout_spl("news", maze, (0, 1, 5), actions[0]) == pytest.approx(79 / 105)


def test_spl_of_a_hand_made_diffdrive_maze_excludes_only_the_goal_orientation():
    """One free cell, goal facing N: E is 1 turn away (left), W 1 (right), S 2. Always turning
    right takes E 3 turns (E->S->W->N), S 2, W 1: SPL (1/3 + 1 + 1) / 3."""
    maze = np.zeros((7, 7), np.uint8)
    maze[3, 3] = 1
    maps = np.zeros((1, 4, 7, 7), np.uint8)
    maps[0, 0, 3, 3] = 1
    right = np.full((1, 4, 7, 7), 1)
    m = jgppn.policy_metrics("diffdrive", maze[None], maps, right)
    assert float(m.spl[0]) == pytest.approx(7 / 9, abs=1e-6)
    assert float(m.success[0]) == pytest.approx(1.0)


def test_spl_without_eligible_states_is_one():
    """Only the goal is free, or every other free state has no path: SPL is 1.0 (no NaN),
    whatever the policy."""
    only_goal = np.zeros((7, 7), np.uint8)
    only_goal[2, 2] = 1
    cut_off = only_goal.copy()
    cut_off[4:6, 4:6] = 1  # free, but walled off from the goal
    maps = np.zeros((2, 1, 7, 7), np.uint8)
    maps[:, 0, 2, 2] = 1
    for actions in (np.zeros((2, 1, 7, 7), int), np.full((2, 1, 7, 7), 3)):
        m = jgppn.policy_metrics("news", np.stack([only_goal, cut_off]), maps, actions)
        np.testing.assert_array_equal(np.asarray(m.spl), [1.0, 1.0])
        assert rollout_spl("news", cut_off, (0, 2, 2), actions[1]) == 1.0
