"""%Opt / %Suc against explicit Python rollouts of random and perturbed-oracle policies."""

import jax
import numpy as np
import pytest

import jgppn
from jgppn.mazes import generate_mazes_and_goals
from tests.reference import NUM_ACTIONS, rollout_distance, rollout_metrics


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
