"""Run by tests/test_import_safety.py in a fresh interpreter: ``python first_use_worker.py
jit|vmap``. Each part's modules are imported for the first time inside the transform (``vmap``:
``jax.jit(jax.vmap(f))``, so that an import-time array would be a tracer there too), which
traces it twice with different shapes. Maze generation and the exact planner are checked
against the same calls outside any transform; a planner's logits and a training run's losses
against the other trace (the same key gives the same parameters, so the smaller trace's rows
are the larger's first rows). Prints ``ok <part>`` per part.

The jit part of maze generation is the package's own example of a first use under jit::

    g = jax.jit(lambda k, n: jgppn.generate_mazes(k, n, 15, "news"), static_argnums=1)
    g(jax.random.key(0), 4); g(jax.random.key(0), 8)
"""

from __future__ import annotations

import sys

import jax
import numpy as np

import jgppn

MODE = sys.argv[1]
SIZE = 7

def fresh(*modules: str) -> None:
    """The modules are not imported yet: the next transform imports them."""
    loaded = [m for m in modules if m in sys.modules]
    assert not loaded, f"already imported before the transform: {loaded}"

keys = jax.random.split(jax.random.key(0), 3)

# -- maze generation (jgppn.worlds.mazes, jgppn.worlds.mechanisms)
fresh("jgppn.worlds.mazes", "jgppn.worlds.mechanisms")
if MODE == "jit":
    g = jax.jit(lambda k, n: jgppn.generate_mazes(k, n, 15, "news"), static_argnums=1)
    (first, _), (second, second_maps) = g(jax.random.key(0), 4), g(jax.random.key(0), 8)
    assert first.shape == (4, 15, 15) and second.shape == (8, 15, 15)
    for traced_out, eager in zip((second, second_maps),
                                 jgppn.generate_mazes(jax.random.key(0), 8, 15, "news"),
                                 strict=True):
        np.testing.assert_array_equal(traced_out, eager)
else:
    g = jax.jit(jax.vmap(lambda k: jgppn.generate_mazes(k, 4, 15, "news")))
    (first, _), (second, second_maps) = g(keys[:2]), g(keys)
    assert first.shape == (2, 4, 15, 15) and second.shape == (3, 4, 15, 15)
    for i in range(3):
        eager = jgppn.generate_mazes(keys[i], 4, 15, "news")
        np.testing.assert_array_equal(second[i], eager[0])
        np.testing.assert_array_equal(second_maps[i], eager[1])
print("ok mazes", flush=True)

mazes, goal_maps = jgppn.generate_mazes(keys[1], 12, SIZE, "news")

# -- the exact planner (jgppn.worlds.planning); the larger trace checked against eager calls
fresh("jgppn.worlds.planning")
if MODE == "jit":
    plan = jax.jit(lambda m, g: (jgppn.optimal_distances("news", m, g),
                                 jgppn.optimal_actions(keys[0], "news", m, g)))
    small, (dist, act) = (plan(mazes[:n], goal_maps[:n]) for n in (4, 8))
    assert small[0].shape == (4, 1, SIZE, SIZE)
    np.testing.assert_array_equal(dist, jgppn.optimal_distances("news", mazes[:8],
                                                                goal_maps[:8]))
    np.testing.assert_array_equal(act, jgppn.optimal_actions(keys[0], "news", mazes[:8],
                                                             goal_maps[:8]))
else:
    plan = jax.jit(jax.vmap(lambda m, g: (jgppn.optimal_distances("news", m, g),
                                          jgppn.optimal_action_mask("news", m, g))))
    halves = {n: (mazes[:n].reshape(2, n // 2, SIZE, SIZE),
                  goal_maps[:n].reshape(2, n // 2, 1, SIZE, SIZE)) for n in (4, 8)}
    small, (dist, mask) = (plan(*halves[n]) for n in (4, 8))
    assert small[0].shape == (2, 2, 1, SIZE, SIZE)
    for i in range(2):
        m, g = halves[8][0][i], halves[8][1][i]
        np.testing.assert_array_equal(dist[i], jgppn.optimal_distances("news", m, g))
        np.testing.assert_array_equal(mask[i], jgppn.optimal_action_mask("news", m, g))
print("ok planning", flush=True)

# -- a planner's init and apply (jgppn.models)
fresh("jgppn.models", "jgppn.models.gppn")


def logits_of(key, m, g):
    planner = jgppn.make_planner(jgppn.PlannerConfig(model="gppn", mechanism="news", k=2, f=3,
                                                     l_h=2))
    return planner.apply(planner.init(key, m, g), m, g)


# The same key gives the same parameters and each maze is planned on its own, so the
# smaller trace's logits are the larger's first rows; another key gives other logits.
if MODE == "jit":
    apply = jax.jit(logits_of)
    small, large = (apply(keys[2], mazes[:n], goal_maps[:n]) for n in (2, 4))
    assert small.shape == (2, 4, 1, SIZE, SIZE) and large.shape == (4, 4, 1, SIZE, SIZE)
else:
    apply = jax.jit(jax.vmap(logits_of, in_axes=(0, None, None)))
    small, large = (apply(keys[:n], mazes[:2], goal_maps[:2]) for n in (2, 3))
    assert small.shape == (2, 2, 4, 1, SIZE, SIZE) and large.shape == (3, 2, 4, 1, SIZE, SIZE)
    assert not np.allclose(large[0], large[2])
np.testing.assert_allclose(large[:2], small, rtol=1e-5, atol=1e-6)
print("ok planner", flush=True)

# -- a training run (jgppn.train.*, jgppn.worlds.data, jgppn.worlds.metrics)
fresh("jgppn.train.training", "jgppn.train.engine", "jgppn.worlds.data")
actions = np.asarray(jgppn.optimal_actions(keys[2], "news", mazes, goal_maps), np.uint8)
mazes, goal_maps = np.asarray(mazes), np.asarray(goal_maps)


def losses(key, m, g, a):
    split = jgppn.Split(m, g, a, 4)
    data = jgppn.prepare_data(jgppn.Dataset("news", SIZE, split, split, split))
    config = jgppn.TrainConfig(planner=jgppn.PlannerConfig(model="vin", mechanism="news", k=2,
                                                           f=3, l_h=2, l_q=2),
                               epochs=1, batch_size=4, eval_batch_size=4, micro_batch=4)
    return jgppn.train_run(config, key, jgppn.HParams(), data)[1]["train_loss"]


if MODE == "jit":
    train = jax.jit(losses)
    small, large = (train(keys[0], mazes[:n], goal_maps[:n], actions[:n]) for n in (8, 12))
    assert small.shape == large.shape == (1,)
    # a 4-action cross-entropy starts near log 4 and one epoch moves it only a little
    assert np.all(np.abs(np.concatenate([small, large]) - np.log(4)) < 0.5), (small, large)
else:
    train = jax.jit(jax.vmap(losses, in_axes=(0, None, None, None)))
    small, large = (train(keys[:n], mazes[:8], goal_maps[:8], actions[:8]) for n in (2, 3))
    assert small.shape == (2, 1) and large.shape == (3, 1)
    np.testing.assert_allclose(large[:2], small, rtol=1e-6)
    assert np.all(np.abs(large - np.log(4)) < 0.5), large
print("ok training", flush=True)
