"""The adaptive highway loss (jgppn.models.highway): every planner's in-scan sum against a
Python-unrolled one, its gradients, its memory, and the training loss and flags built on it."""

from __future__ import annotations

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.cli.cli import add_training_flags, configs_from_args
from jgppn.models import PlannerConfig, make_planner
from jgppn.models.highway import NEVER, Highway
from jgppn.train.engine import take
from jgppn.train.training import PlannerTask, TrainConfig
from jgppn.worlds.planning import unreachable_distance
from tests.test_models import FAST_COMPILE, init

PLANNERS = {"vin": dict(model="vin", l_q=3), "gppn": dict(model="gppn"),
            "gppn-full": dict(model="gppn", gppn_gate="full"),
            "hypervin": dict(model="hypervin", l_q=2), "dtvin": dict(model="dtvin", l_q=2)}
FORMS = ("custom", "conv", "autodiff", "reference")


def planner_config(name, k, **changes):
    return PlannerConfig(k=k, f=3, l_h=4, **{**PLANNERS[name], **changes})


@pytest.fixture(scope="module")
def batch(data):
    """Two 7x7 NEWS mazes with their labels and exact shortest-path lengths; the planners
    read the mazes plus noise (no ties at a max, so gradients have one right answer)."""
    part = take(data.train, jnp.arange(2))
    rng = np.random.default_rng(0)
    mazes = part.mazes.astype(jnp.float32) + 0.3 * rng.random(part.mazes.shape, np.float32)
    goals = part.goal_maps.astype(jnp.float32) + 0.3 * rng.random(part.goal_maps.shape,
                                                                  np.float32)
    size = part.mazes.shape[-1]
    lengths = np.where(np.asarray(part.distances) < unreachable_distance(1, size),
                       np.asarray(part.distances), NEVER)
    return part, mazes, goals, np.asarray(part.actions, np.int64), lengths


def unrolled_sum(cfg, params, mazes, goals, actions, lengths, every):
    """The highway sum by hand: layer n's logits from the reference planner run with K = n
    (the layers of a planner do not depend on K), then a float64 masked cross-entropy."""
    total = 0.0
    for n in range(every, cfg.k + 1, every):
        module = make_planner(dataclasses.replace(cfg, k=n, impl="reference"))
        apply = jax.jit(module.apply, compiler_options=FAST_COMPILE)
        logits = np.asarray(apply({"params": params}, mazes, goals), np.float64)
        log_probs = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
        picked = np.take_along_axis(log_probs, actions[:, None], axis=1)[:, 0]
        total -= np.sum(picked * (lengths <= n))
    return total


@functools.partial(jax.jit, static_argnums=(0, 5), compiler_options=FAST_COMPILE)
def highway_forward(module, params, mazes, goals, hw_arrays, every):
    return module.apply({"params": params}, mazes, goals, highway=Highway(*hw_arrays, every))


@functools.partial(jax.jit, static_argnums=(0, 5), compiler_options=FAST_COMPILE)
def highway_and_grads(module, params, mazes, goals, hw_arrays, every):
    def term(p):
        logits, h = module.apply({"params": p}, mazes, goals,
                                 highway=Highway(*hw_arrays, every))
        return h, logits

    (h, logits), grads = jax.value_and_grad(term, has_aux=True)(params)
    return h, logits, grads


# (K, J, forms): layers 3 and 6 of 7 (a plain update after the last scored layer) in every
# form, remat splitting the runs; J = 1 scores layer 1 too (the stem's or the first update's).
CASES = [(7, 3, (("custom", 0), ("conv", 0), ("autodiff", 2), ("reference", 0))),
         (3, 1, (("custom", 0),))]


@pytest.mark.parametrize("name", list(PLANNERS))
def test_in_scan_sum_matches_the_unrolled_sum(batch, name):
    """Every form's in-scan sum equals the unrolled one, and its logits on the highway path
    are the plain reference planner's (gradients: the next test)."""
    _, mazes, goals, actions, lengths = batch
    hw = (jnp.asarray(actions), jnp.asarray(lengths))
    for k, every, forms in CASES:
        cfg = planner_config(name, k)
        params = init(make_planner(cfg), mazes, goals)
        want = unrolled_sum(cfg, params, mazes, goals, actions, lengths, every)
        assert want > 0
        plain = jax.jit(make_planner(dataclasses.replace(cfg, impl="reference")).apply,
                        compiler_options=FAST_COMPILE)({"params": params}, mazes, goals)
        for impl, remat in forms:
            module = make_planner(dataclasses.replace(cfg, impl=impl, remat=remat))
            logits, got = highway_forward(module, params, mazes, goals, hw, every)
            np.testing.assert_allclose(float(got), want, rtol=1e-5, err_msg=f"{impl} {remat}")
            np.testing.assert_allclose(logits, plain, rtol=1e-5, atol=1e-5,
                                       err_msg=f"{impl} {remat}")


@pytest.mark.parametrize("name", list(PLANNERS))
def test_gradients_match_the_unrolled_sum(batch, name):
    """d(highway sum)/d(params) against JAX's gradient of the Python-unrolled sum (reference
    planners with K = n, summed in a Python loop)."""
    _, mazes, goals, actions, lengths = batch
    k, every = 6, 2
    cfg = planner_config(name, k)
    params = init(make_planner(cfg), mazes, goals)
    a = jnp.asarray(actions)[:, None].astype(jnp.int32)

    def unrolled(p):
        total = 0.0
        for n in range(every, k + 1, every):
            module = make_planner(dataclasses.replace(cfg, k=n, impl="reference"))
            log_probs = jax.nn.log_softmax(module.apply({"params": p}, mazes, goals), axis=1)
            picked = jnp.take_along_axis(log_probs, a, axis=1)[:, 0]
            total = total - jnp.sum(jnp.where(jnp.asarray(lengths) <= n, picked, 0.0))
        return total

    want = jax.jit(jax.grad(unrolled), compiler_options=FAST_COMPILE)(params)
    hw = (jnp.asarray(actions), jnp.asarray(lengths))
    for impl, remat in (("custom", -1),):
        module = make_planner(dataclasses.replace(cfg, impl=impl, remat=remat))
        _, _, got = highway_and_grads(module, params, mazes, goals, hw, every)
        for (path, g), w in zip(jax.tree_util.tree_leaves_with_path(got),
                                jax.tree.leaves(want), strict=True):
            scale = float(np.abs(w).max())
            assert scale > 0, jax.tree_util.keystr(path)
            np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5 * scale,
                                       err_msg=f"{impl} {jax.tree_util.keystr(path)}")


def grad_temp_bytes(cfg, with_highway):
    mazes, goals = jnp.zeros((4, 10, 10)), jnp.zeros((4, 1, 10, 10))
    labels = jnp.zeros((4, 1, 10, 10), jnp.int32)
    module = make_planner(cfg)
    params = jax.eval_shape(module.init, jax.random.key(0), mazes, goals)["params"]

    def loss(p):
        if with_highway:
            return module.apply({"params": p}, mazes, goals,
                                highway=Highway(labels, labels, 2))[1]
        return module.apply({"params": p}, mazes, goals).sum()

    compiled = jax.jit(jax.grad(loss), compiler_options=FAST_COMPILE).lower(params).compile()
    return compiled.memory_analysis().temp_size_in_bytes


@pytest.mark.parametrize("model", ["vin", "dtvin"])
def test_no_layer_logits_are_kept(model):
    """Each extra layer costs the highway path about what it costs the plain recurrence
    (XLA's memory analysis of the gradient, K 33 -> 65): no per-layer logits, softmax or
    loop constants are stacked. A layer's logits alone are A·O = 4 floats per cell; the
    allowance is one float per cell per layer."""
    cfg = PlannerConfig(model=model, impl="conv", f=3, l_h=8, l_q=8)
    per_layer = {}
    for hw in (False, True):
        small, large = (grad_temp_bytes(dataclasses.replace(cfg, k=k), hw) for k in (33, 65))
        per_layer[hw] = (large - small) / 32
    cells = 4 * 10 * 10
    assert per_layer[True] <= per_layer[False] + 4 * cells, per_layer


def test_training_loss_with_the_highway_term(batch):
    """PlannerTask.loss = (CE_sum(final) + H / (K // J)) / count, H by hand; off by default."""
    part, _, _, actions, lengths = batch
    planner = planner_config("vin", 6)
    params = init(make_planner(planner), part.mazes, part.goal_maps)
    count = jnp.float32(2 * 49)
    on = TrainConfig(planner=planner, highway_loss=True, highway_interval=2)
    got, logits = PlannerTask(on).loss(params, part, count)
    final = np.asarray(logits, np.float64)
    log_probs = final - np.log(np.exp(final).sum(axis=1, keepdims=True))
    main = -np.take_along_axis(log_probs, actions[:, None], axis=1).sum()
    term = unrolled_sum(planner, params, part.mazes, part.goal_maps, actions, lengths, 2)
    np.testing.assert_allclose(float(got), (main + term / 3) / 98, rtol=1e-5)
    off, _ = PlannerTask(TrainConfig(planner=planner)).loss(params, part, count)
    np.testing.assert_allclose(float(off), main / 98, rtol=1e-5)
    assert lengths.max() == NEVER  # walls never enter a term


def test_flags_and_validation():
    parser = argparse.ArgumentParser()
    add_training_flags(parser)
    default, _ = configs_from_args(parser.parse_args([]))
    assert (default.highway_loss, default.highway_interval) == (False, 10)
    on, _ = configs_from_args(parser.parse_args(["--highway-loss", "--highway-interval", "5"]))
    assert (on.highway_loss, on.highway_interval) == (True, 5)
    for bad in (0, -3, True, 2.5):
        with pytest.raises(ValueError, match=f"highway_interval must be .*got {bad!r}"):
            TrainConfig(highway_interval=bad)
    with pytest.raises(ValueError, match="highway_loss is not available for model 'symvin'"):
        TrainConfig(planner=PlannerConfig(model="symvin"), highway_loss=True)
    module = make_planner(planner_config("vin", 3))
    mazes, goals, labels = (jnp.zeros(s) for s in ((1, 5, 5), (1, 1, 5, 5), (1, 1, 5, 5)))
    params = init(module, mazes, goals)
    with pytest.raises(ValueError, match="highway interval must be an integer >= 1, got 0"):
        module.apply({"params": params}, mazes, goals, highway=Highway(labels, labels, 0))
