"""jgppn.analysis.diagnostics against plain-Python rollouts, BFS and a hand-written Spearman."""

import json

import numpy as np
import pytest

import jgppn
from jgppn.analysis.diagnostics import (
    band_names,
    check_edges,
    diagnose,
    distance_bands,
    value_rank_correlation,
)
from jgppn.cli.commands import main as jgppn_main
from jgppn.worlds.mazes import generate_mazes_and_goals
from tests.reference import NUM_ACTIONS, bfs_distances, rollout_distance, step


def _setup(mechanism, size, num, seed):
    import jax

    mazes, maps, goals = generate_mazes_and_goals(jax.random.key(seed), num, size, mechanism)
    mazes, maps, goals = np.asarray(mazes), np.asarray(maps), np.asarray(goals)
    oracle = np.asarray(jgppn.optimal_actions(jax.random.key(seed), mechanism, mazes, maps))
    rng = np.random.default_rng(seed)
    flip = rng.random(maps.shape) < 0.3
    actions = np.where(flip, rng.integers(0, NUM_ACTIONS[mechanism], size=maps.shape), oracle)
    return mazes, maps, goals, actions


def _python_bands(mechanism, mazes, goals, actions, edges):
    """Per band: states, path-optimal, first-action-optimal and path-success counts by
    explicit rollouts."""
    counts = np.zeros((4, len(edges)), dtype=np.int64)
    for maze, goal, acts in zip(mazes, goals, actions, strict=True):
        goal = tuple(int(g) for g in goal)
        dist = bfs_distances(mechanism, maze, goal)
        for state in zip(*np.nonzero(dist > 0), strict=True):
            state = tuple(int(v) for v in state)
            d = dist[state]
            band = max(i for i, e in enumerate(edges) if e <= d) if d >= edges[0] else None
            if band is None:
                continue
            counts[0, band] += 1
            steps = rollout_distance(mechanism, maze, goal, acts, state)
            counts[1, band] += steps == d
            counts[3, band] += steps >= 0
            nxt = step(mechanism, maze, state, int(acts[state]))
            counts[2, band] += dist[nxt] == d - 1
    return counts


@pytest.mark.parametrize("mechanism,size,edges", [("news", 9, (1, 3, 6, 10)),
                                                  ("diffdrive", 7, (2, 5, 9))])
def test_distance_bands_equal_python_rollouts(mechanism, size, edges):
    mazes, maps, goals, actions = _setup(mechanism, size, 5, seed=size)
    distances = jgppn.optimal_distances(mechanism, mazes, maps)
    got = distance_bands(mechanism, mazes, maps, actions, distances, edges)
    expected = _python_bands(mechanism, mazes, goals, actions, edges)
    np.testing.assert_array_equal(got["states"], expected[0])
    np.testing.assert_array_equal(got["path_optimal"], expected[1])
    np.testing.assert_array_equal(got["action_optimal"], expected[2])
    np.testing.assert_array_equal(got["path_success"], expected[3])
    assert (expected[1] < expected[0]).any()  # the perturbed policy errs somewhere
    assert (expected[3] < expected[0]).any()  # and fails to arrive somewhere


def _python_spearman(x, y):
    """Pearson correlation of mean ranks, written out with sorting loops."""
    def ranks(values):
        order = sorted(range(len(values)), key=lambda i: values[i])
        out = [0.0] * len(values)
        i = 0
        while i < len(order):
            j = i
            while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
                j += 1
            for t in range(i, j + 1):
                out[order[t]] = (i + j) / 2 + 1
            i = j + 1
        return out

    rx, ry = ranks(list(x)), ranks(list(y))
    mx, my = sum(rx) / len(rx), sum(ry) / len(ry)
    cov = sum((a - mx) * (b - my) for a, b in zip(rx, ry, strict=True))
    vx = sum((a - mx) ** 2 for a in rx)
    vy = sum((b - my) ** 2 for b in ry)
    return cov / (vx * vy) ** 0.5


def test_value_rank_correlation_equals_a_python_spearman():
    mazes, maps, goals, _ = _setup("news", 9, 4, seed=3)
    distances = np.asarray(jgppn.optimal_distances("news", mazes, maps))
    rng = np.random.default_rng(0)
    values = -distances + rng.integers(-3, 4, size=distances.shape)  # noisy, with ties
    got = value_rank_correlation("news", mazes, values, distances)
    for i in range(4):
        reach = bfs_distances("news", mazes[i], tuple(int(g) for g in goals[i])) >= 0
        expected = _python_spearman(values[i][reach], -distances[i][reach])
        assert got[i] == pytest.approx(expected, abs=1e-12)
        assert 0 < got[i] < 1
    np.testing.assert_allclose(value_rank_correlation("news", mazes, -distances, distances), 1)
    np.testing.assert_allclose(value_rank_correlation("news", mazes, distances, distances), -1)
    assert np.isnan(value_rank_correlation("news", mazes, np.zeros(distances.shape),
                                           distances)).all()


@pytest.mark.parametrize("edges", [(), (0, 5), (5, 5), (5, 3), (1.5, 3), (True, 4)])
def test_bad_edges_are_named(edges):
    with pytest.raises(ValueError, match="strictly increasing integers >= 1, got"):
        check_edges(edges)


def test_band_names():
    assert band_names((1, 5, 10, 11, 30)) == ["1-4", "5-9", "10", "11-29", "30+"]


def test_diagnose_a_pretrained_vin_agrees_with_the_metric():
    config, params = jgppn.pretrained("vin-news-15")
    mazes, maps, _, _ = _setup("news", 15, 6, seed=4)
    distances = jgppn.optimal_distances("news", mazes, maps)
    result = diagnose(config, params, mazes, maps, distances, (1, 10, 20), batch_size=4)
    # %Opt over reachable states = goal states (always optimal) + path-optimal band states
    logits = jgppn.make_planner(config).apply({"params": params}, mazes, maps)
    actions = jgppn.actions_from_logits(logits)
    reach = jgppn.policy_metrics("news", mazes, maps, actions, reachable_only=True)
    reachable = (np.asarray(distances) < jgppn.unreachable_distance(1, 15)).reshape(6, -1)
    in_bands = sum(b["states"] for b in result["bands"])
    assert in_bands == reachable.sum() - len(mazes)  # every reachable state but the goals
    path_optimal = sum(round(b["opt"] * b["states"]) for b in result["bands"])
    optimal_states = np.asarray(reach.optimal) * reachable.sum(axis=1)
    assert path_optimal + len(mazes) == pytest.approx(optimal_states.sum(), abs=0.01)
    # a trained VIN's value map ranks the states by nearness to the goal, roughly
    # (median 0.83 on these six mazes)
    assert result["value_rank_correlation"]["median"] > 0.5
    assert [b["distances"] for b in result["bands"]] == ["1-9", "10-19", "20+"]
    assert all(b["mean_value"] is not None for b in result["bands"])


def test_evaluate_by_distance_on_the_command_line(capsys):
    rc = jgppn_main(["evaluate", "--pretrained", "vin-news-15", "--mazes", "4",
                     "--by-distance", "1,10"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "rank correlation of v^K with -distance" in out
    results = json.loads(out.strip().splitlines()[-1])
    assert [b["distances"] for b in results["test"]["by_distance"]["bands"]] == ["1-9", "10+"]


@pytest.mark.parametrize("flag,message", [("1,x", "give comma-separated integers"),
                                          ("5,3", "strictly increasing")])
def test_evaluate_by_distance_bad_edges(flag, message, capsys):
    rc = jgppn_main(["evaluate", "--pretrained", "vin-news-15", "--mazes", "4",
                     "--by-distance", flag])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"--by-distance {flag!r}" in err and message in err
