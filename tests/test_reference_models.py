"""The optimised planners against the plain ones of jgppn.models.reference, and the
``PlannerConfig.impl`` setting (validation, per-backend choice, CLI, old configs, cache keys).

The references (lax.conv everywhere, the textbook LSTM cell, JAX's own gradients) share no
code with the optimised forms' recurrences; tests/test_models.py checks both against float64
numpy forwards as a second, independent reference.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.cli.cli import add_training_flags, configs_from_args
from jgppn.models import (
    GPPN,
    VIN,
    PlannerConfig,
    ReferenceGPPN,
    ReferenceHyperVIN,
    ReferenceVIN,
    make_planner,
    resolve_impl,
)
from jgppn.models.config import IMPLS, impl_for_backend
from jgppn.models.reference import conv, lstm_cell, value_max
from tests.test_models import FAST_COMPILE, init, inputs, np_conv, np_sigmoid

MECHANISMS = ("news", "moore", "diffdrive")
FORMS = ("custom", "conv", "autodiff")
# (model, gate): GPPN with both gates, VIN, Hyper-VIN; tiny widths so that each compiles fast.
PLANNERS = {"gppn-single": dict(model="gppn", gppn_gate="single", k=4, f=3, l_h=5),
            "gppn-full": dict(model="gppn", gppn_gate="full", k=4, f=3, l_h=4),
            "vin": dict(model="vin", k=4, f=3, l_h=5, l_q=3),
            "hypervin": dict(model="hypervin", k=3, f=3, l_h=4, l_q=2),
            # the hypernetwork seeing only each cell's own input (PlannerConfig.hyper_kernel)
            "hypervin-h1": dict(model="hypervin", k=3, f=3, l_h=4, l_q=2, hyper_kernel=1)}
RTOL = 1e-5  # relative to the largest magnitude of each compared array


def config(name: str, mechanism: str, impl: str = "auto") -> PlannerConfig:
    return PlannerConfig(mechanism=mechanism, impl=impl, **PLANNERS[name])


def weights(shape):
    """A fixed pseudo-random cotangent for the logits."""
    return jnp.sin(jnp.arange(np.prod(shape), dtype=jnp.float32)).reshape(shape)


@functools.partial(jax.jit, static_argnums=(0,), compiler_options=FAST_COMPILE)
def logits_and_grads(planner, params, mazes, goals):
    """Logits and the gradient w.r.t. every parameter of a fixed linear function of them."""
    def loss(p):
        out = planner.apply({"params": p}, mazes, goals)
        return jnp.sum(out * weights(out.shape)), out

    grads, out = jax.grad(loss, has_aux=True)(params)
    return out, grads


def assert_close(got, want, what: str):
    got, want = np.asarray(got), np.asarray(want)
    scale = float(np.abs(want).max())
    assert scale > 0, f"{what}: the reference is all zeros, nothing is compared"
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * scale, err_msg=what)


# ---------------------------------------------------------------- the forms against the reference


# Every mechanism (O = 1 and 4, A = 3, 4, 8) and both parities of the maze size (the patch
# and shift helpers pad by F//2 on each side); diffdrive at size 7 is in the next test too.
CASES = (("news", 8), ("moore", 7), ("diffdrive", 8))


def _form_cases():
    """(name, impl, mechanism, size): every planner's forms in every case; the 1x1
    hypernetwork, which changes only the stem the forms share, in its custom form on
    diffdrive (O=4) only."""
    for mechanism, size in CASES:
        for name in PLANNERS:
            forms = FORMS if not name.startswith("hypervin") else ("custom", "autodiff")
            for impl in forms:
                if name != "hypervin-h1" or (impl, mechanism) == ("custom", "diffdrive"):
                    yield name, impl, mechanism, size


@pytest.mark.parametrize("name,impl,mechanism,size", list(_form_cases()))
def test_forms_match_reference(name, impl, mechanism, size):
    """Logits and all parameter gradients of each optimised form ("custom", "conv",
    "autodiff"; Hyper-VIN's "conv" is its "autodiff") equal the reference's."""
    mazes, goals = inputs(mechanism, batch=2, size=size, seed=size)
    reference = make_planner(config(name, mechanism, "reference"))
    params = init(reference, mazes, goals, seed=size)
    want_logits, want_grads = logits_and_grads(reference, params, mazes, goals)
    got_logits, got_grads = logits_and_grads(make_planner(config(name, mechanism, impl)),
                                             params, mazes, goals)
    assert_close(got_logits, want_logits, f"{name} {impl} logits")
    assert jax.tree.structure(got_grads) == jax.tree.structure(want_grads)
    for path, got in jax.tree_util.tree_leaves_with_path(got_grads):
        want = functools.reduce(lambda t, k: t[k.key], path, want_grads)
        assert_close(got, want, f"{name} {impl} d/d{jax.tree_util.keystr(path)}")


@pytest.mark.parametrize("name", list(PLANNERS))
def test_reference_intermediates_match(name):
    """The hidden / value maps returned with return_intermediates agree too."""
    mazes, goals = inputs("diffdrive", size=7)
    reference = make_planner(config(name, "diffdrive", "reference"))
    fast = make_planner(config(name, "diffdrive"))
    params = init(reference, mazes, goals)
    run = jax.jit(lambda m, p: m.apply({"params": p}, mazes, goals, return_intermediates=True),
                  static_argnums=0, compiler_options=FAST_COMPILE)
    (want, want_maps), (got, got_maps) = run(reference, params), run(fast, params)
    assert set(got_maps) == set(want_maps) and got_maps.keys()
    assert_close(got, want, "logits")
    for key, maps in got_maps.items():
        assert maps.shape == want_maps[key].shape and maps.dtype == jnp.float32
        assert_close(maps, want_maps[key], key)


@pytest.mark.parametrize("name", list(PLANNERS))
def test_reference_initialises_the_same_parameters(name):
    """Same names, shapes and values from the same key: "reference" is a drop-in."""
    mazes, goals = inputs("diffdrive", size=5)
    key = jax.random.key(3, impl="rbg")
    fast = jax.jit(make_planner(config(name, "diffdrive")).init,
                   compiler_options=FAST_COMPILE)(key, mazes, goals)
    plain = jax.jit(make_planner(config(name, "diffdrive", "reference")).init,
                    compiler_options=FAST_COMPILE)(key, mazes, goals)
    assert jax.tree.structure(fast) == jax.tree.structure(plain)
    for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(plain), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype == jnp.float32
        np.testing.assert_array_equal(a, b)


def test_make_planner_builds_the_reference_classes():
    for name, cls in (("gppn-single", ReferenceGPPN), ("gppn-full", ReferenceGPPN),
                      ("vin", ReferenceVIN), ("hypervin", ReferenceHyperVIN)):
        planner = make_planner(config(name, "moore", "reference"))
        assert isinstance(planner, cls)
    assert make_planner(config("gppn-full", "news", "reference")).gate == "full"


# ---------------------------------------------------------------- the reference's pieces by hand


def test_reference_conv_and_cell_against_numpy():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2, 5, 6, 3)).astype(np.float32)
    kernel = rng.standard_normal((3, 3, 3, 4)).astype(np.float32)
    bias = rng.standard_normal(4).astype(np.float32)
    np.testing.assert_allclose(conv(x, kernel, bias), np_conv(x, kernel, bias), rtol=1e-5,
                               atol=1e-5)
    a = rng.standard_normal((7, 8)).astype(np.float32)  # l_h = 2: gates (i, f, g, o)
    c = rng.standard_normal((7, 2)).astype(np.float32)
    h_new, c_new = lstm_cell(a, c)
    want_c = np_sigmoid(a[:, 2:4]) * c + np_sigmoid(a[:, 0:2]) * np.tanh(a[:, 4:6])
    np.testing.assert_allclose(c_new, want_c, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(h_new, np_sigmoid(a[:, 6:8]) * np.tanh(want_c), rtol=1e-6,
                               atol=1e-6)
    q = np.arange(2 * 3, dtype=np.float32).reshape(1, 1, 1, 6) % 4  # O=2, l_q=3: 0 1 2 | 3 0 1
    np.testing.assert_array_equal(value_max(q, 2)[0, 0, 0], [2.0, 3.0])


# ---------------------------------------------------------------- PlannerConfig.impl


def test_impl_validation_and_resolution():
    with pytest.raises(ValueError, match="'fast'"):
        PlannerConfig(impl="fast")
    with pytest.raises(ValueError, match="'cuda'"):
        impl_for_backend("cuda", "gpu")
    assert PlannerConfig().impl == "auto"
    assert resolve_impl(PlannerConfig(), "cpu") == "custom"
    assert resolve_impl(PlannerConfig(), "gpu") == "conv"
    assert resolve_impl(PlannerConfig(), "tpu") == "conv"
    for impl in IMPLS[1:]:  # every explicit form is itself on every backend
        assert {resolve_impl(PlannerConfig(impl=impl), b) for b in ("cpu", "gpu")} == {impl}
    here = "custom" if jax.default_backend() == "cpu" else "conv"
    assert resolve_impl(PlannerConfig()) == here
    mazes, goals = inputs("news")
    for module in (GPPN(4, 1, k=2, f=3, l_h=4, impl="reference"),
                   VIN(4, 1, k=2, f=3, l_h=4, l_q=2, impl="fast")):
        with pytest.raises(ValueError, match="'reference'|'fast'"):
            jax.eval_shape(module.init, jax.random.key(0), mazes, goals)


@pytest.mark.parametrize("name", ["gppn-single", "vin"])
def test_auto_on_cpu_and_forced_accelerator_choice(name):
    """"auto" here is "custom" exactly; the accelerator's choice, forced on CPU through
    resolve_impl, gives the same logits and gradients within float32 rounding."""
    mazes, goals = inputs("news", size=8)
    cfg = config(name, "news")
    cpu = make_planner(cfg)
    params = init(cpu, mazes, goals)
    auto = logits_and_grads(cpu, params, mazes, goals)
    custom = logits_and_grads(make_planner(dataclasses.replace(cfg, impl="custom")), params,
                              mazes, goals)
    jax.tree.map(np.testing.assert_array_equal, auto, custom)
    gpu_cfg = dataclasses.replace(cfg, impl=resolve_impl(cfg, "gpu"))
    assert gpu_cfg.impl == "conv"
    gpu = logits_and_grads(make_planner(gpu_cfg), params, mazes, goals)
    jax.tree.map(lambda g, w: assert_close(g, w, name), gpu, auto)


def test_cli_impl_flag():
    parser = argparse.ArgumentParser()
    add_training_flags(parser)
    config_default, _ = configs_from_args(parser.parse_args([]))
    assert config_default.planner.impl == "auto"
    config_conv, _ = configs_from_args(parser.parse_args(["--impl", "conv"]))
    assert config_conv.planner.impl == "conv"
    with pytest.raises(ValueError, match="'matmul'"):
        configs_from_args(parser.parse_args(["--impl", "matmul"]))


def test_old_config_without_impl_loads_with_the_default():
    from jgppn.train.run import config_from_dict, config_to_dict
    from jgppn.train.training import TrainConfig

    stored = config_to_dict(TrainConfig(planner=PlannerConfig(model="vin", k=4)))
    del stored["planner"]["impl"]
    loaded = config_from_dict(stored)
    assert loaded.planner == PlannerConfig(model="vin", k=4) and loaded.planner.impl == "auto"


def test_impl_leaves_cached_spec_keys_unchanged():
    """The field is a PlannerConfig one, not a sweep-spec key: the cpu preset's Table 1 specs
    still hash to the keys of the cells cached in results_cpu/ (read from its result.json)."""
    from jgppn.analysis import reproduce as rp

    path = os.path.join(os.path.dirname(__file__), os.pardir, "results_cpu", "2d-varying-f",
                        "cpu", "result.json")
    with open(path) as handle:
        cached = {row["spec"] for row in json.load(handle)["rows"]}
    plan = rp.kf_plan("cpu", rp.load_paper_tables())
    assert len(cached) == len(plan.specs) == 2  # VIN and GPPN
    assert {rp.spec_key(spec) for spec in plan.specs} == cached

