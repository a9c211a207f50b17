"""DT-VIN (jgppn.models.dtvin): against its plain Python-loop reference (logits, value maps,
gradients) and a float64 numpy forward; its place in the configuration, CLI and engine."""

from __future__ import annotations

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.cli.cli import add_training_flags, configs_from_args
from jgppn.models import DTVIN, PlannerConfig, ReferenceDTVIN, count_params, make_planner
from jgppn.models.config import MODELS
from jgppn.train.training import HParams, TrainConfig, make_train
from jgppn.weights.torch_checkpoint import StateDictError, state_dict_from_params
from tests.test_models import FAST_COMPILE, init, inputs, np_conv, np_input, np_logits

RTOL = 1e-5


def noisy_inputs(mechanism: str, batch: int = 2, size: int = 6, seed: int = 0):
    """Mazes and goal maps plus uniform noise: every cell's window of R + V differs, so no
    latent actions tie at the max (a tie's channel would be set by rounding order, and with
    it the gradient, which two correct forms may then route differently)."""
    mazes, goals = inputs(mechanism, batch, size, seed)
    rng = np.random.default_rng(seed + 1)
    return (mazes + 0.3 * jnp.asarray(rng.random(mazes.shape), jnp.float32),
            goals + 0.3 * jnp.asarray(rng.random(goals.shape), jnp.float32))


def config(mechanism="news", **changes):
    return PlannerConfig(model="dtvin", mechanism=mechanism,
                         **{**dict(k=5, f=3, l_h=4, l_q=3), **changes})


@functools.partial(jax.jit, static_argnums=(0,), compiler_options=FAST_COMPILE)
def logits_and_grads(planner, params, mazes, goals):
    def loss(p):
        out = planner.apply({"params": p}, mazes, goals)
        return jnp.sum(out * jnp.sin(jnp.arange(out.size, dtype=jnp.float32)).reshape(
            out.shape)), out

    grads, out = jax.grad(loss, has_aux=True)(params)
    return out, grads


def assert_close(got, want, what):
    got, want = np.asarray(got), np.asarray(want)
    scale = float(np.abs(want).max())
    assert scale > 0, f"{what}: the reference is all zeros"
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * scale, err_msg=what)


@pytest.mark.parametrize("mechanism", ["news", "diffdrive"])
def test_every_form_matches_the_reference_logits_and_gradients(mechanism):
    mazes, goals = noisy_inputs(mechanism)
    cfg = config(mechanism)
    ref = make_planner(dataclasses.replace(cfg, impl="reference"))
    assert isinstance(ref, ReferenceDTVIN)
    params = init(ref, mazes, goals)
    want_logits, want_grads = logits_and_grads(ref, params, mazes, goals)
    for impl, remat in [("custom", 0), ("conv", 0), ("autodiff", 0), ("custom", -1),
                        ("conv", 2)]:
        module = make_planner(dataclasses.replace(cfg, impl=impl, remat=remat))
        assert isinstance(module, DTVIN)
        got_logits, got_grads = logits_and_grads(module, params, mazes, goals)
        assert_close(got_logits, want_logits, f"{impl} remat {remat} logits")
        for path, g in jax.tree_util.tree_leaves_with_path(got_grads):
            w = functools.reduce(lambda t, k: t[k.key], path, want_grads)
            assert_close(g, w, f"{impl} remat {remat} d{jax.tree_util.keystr(path)}")


def test_value_maps_match_the_reference():
    mazes, goals = noisy_inputs("news")
    cfg = config()
    ref = make_planner(dataclasses.replace(cfg, impl="reference"))
    params = init(ref, mazes, goals)
    _, want = ref.apply({"params": params}, mazes, goals, return_intermediates=True)
    logits, got = make_planner(cfg).apply({"params": params}, mazes, goals,
                                          return_intermediates=True)
    assert got["v"].shape == (cfg.k, 2, 1, 6, 6)
    assert_close(got["v"], want["v"], "v")
    assert_close(logits, make_planner(cfg).apply({"params": params}, mazes, goals), "logits")


def np_dtvin(params, mazes, goals, k, f, l_q, a, o):
    """DT-VIN in float64 numpy, straight from the equations (module docstring)."""
    p = {name: {key: np.asarray(v, np.float64) for key, v in leaf.items()}
         for name, leaf in params.items()}
    x = np_input(mazes, goals)
    r = np_conv(np_conv(x, p["h"]["kernel"], p["h"]["bias"]), p["r"]["kernel"])  # [B,S,S,O]
    logits_t = np_conv(x, p["transition"]["kernel"], p["transition"]["bias"])
    b, s, _, _ = logits_t.shape
    logits_t = logits_t.reshape(b, s, s, l_q * o, f * f * o)
    t = np.exp(logits_t - logits_t.max(-1, keepdims=True))
    t = (t / t.sum(-1, keepdims=True)).reshape(b, s, s, l_q * o, f, f, o)
    half = f // 2

    def qmap(v):
        src = np.pad(r + v, ((0, 0), (half, half), (half, half), (0, 0)))
        q = np.zeros((b, s, s, l_q * o))
        for i in range(s):
            for j in range(s):
                window = src[:, i:i + f, j:j + f, :]  # [B,F,F,O]
                q[:, i, j] = np.einsum("bcuvo,buvo->bc", t[:, i, j], window)
        return q

    v = np.zeros_like(r)
    for _ in range(k):
        v = qmap(v).reshape(b, s, s, o, l_q).max(-1)
    y = qmap(v) @ p["policy"]["kernel"][0, 0]
    return np_logits(y, a, o)


@pytest.mark.parametrize("mechanism", ["news", "diffdrive"])
def test_forward_matches_float64_numpy(mechanism):
    mazes, goals = inputs(mechanism, batch=2, size=5)
    cfg = config(mechanism, k=4, l_q=2)
    module = make_planner(cfg)
    params = init(module, mazes, goals)
    got = module.apply({"params": params}, mazes, goals)
    want = np_dtvin(params, mazes, goals, cfg.k, cfg.f, cfg.l_q, cfg.num_actions,
                    cfg.num_orientations)
    assert_close(got, want, "logits")


def test_parameter_count_and_config():
    cfg = config(f=5, l_h=7, l_q=3, hyper_kernel=1)
    mazes, goals = inputs("news")
    shapes = jax.eval_shape(make_planner(cfg).init, jax.random.key(0), mazes, goals)
    a, o, f, l_h, c = 4, 1, 5, 7, 3
    # stem h (3x3, bias), r (1x1), transition (1x1 of X, bias), policy (1x1)
    want = (9 * (o + 1) * l_h + l_h + l_h * o + (o + 1) * c * o * f * f * o
            + c * o * f * f * o + c * o * a * o)
    assert count_params(shapes["params"]) == want
    assert "dtvin" in MODELS
    assert cfg.cell_width == max(l_h, c * o * f * f * o)


def test_cli_builds_a_dtvin_config():
    parser = argparse.ArgumentParser()
    add_training_flags(parser)
    train, _ = configs_from_args(parser.parse_args(["--model", "dtvin", "--l-q", "4"]))
    assert (train.planner.model, train.planner.l_q) == ("dtvin", 4)
    with pytest.raises(ValueError, match="unknown model 'dtvin2'"):
        configs_from_args(parser.parse_args(["--model", "dtvin2"]))


def test_engine_trains_dtvin(data):
    cfg = TrainConfig(planner=config(k=6, l_h=8, l_q=4), epochs=2, batch_size=16,
                      eval_batch_size=24)
    _, history = make_train(cfg, data)(jax.random.key(0), HParams(learning_rate=3e-3))
    loss = np.asarray(history["train_loss"])
    assert np.all(np.isfinite(loss)) and loss[-1] < loss[0]
    assert 0.0 <= float(history["test_opt"]) <= 1.0


def test_authors_export_refuses_dtvin():
    """The authors' PyTorch code has no DT-VIN: exporting one is one clear error."""
    cfg = config()
    mazes, goals = inputs("news")
    params = init(make_planner(cfg), mazes, goals)
    with pytest.raises(StateDictError, match="the authors' code has no 'dtvin' planner"):
        state_dict_from_params(params, cfg)
