"""PlannerConfig.remat: checkpointed recurrences give the same logits and gradients, and use
less memory; the setting validates, old configs load, cached cell keys stay the same."""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.analysis import reproduce as rp
from jgppn.cli.cli import add_training_flags, configs_from_args
from jgppn.models import GPPN, VIN, PlannerConfig, make_planner
from jgppn.models.remat import checkpointed_steps, segment_length
from jgppn.train.run import config_from_dict, config_to_dict
from jgppn.train.training import TrainConfig
from tests.test_models import FAST_COMPILE, init, inputs, linear_loss_grads

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Every recurrence form: (model, the module's impl or None, GPPN gate).
FORMS = [("gppn", "custom", "single"), ("gppn", "autodiff", "single"),
         ("gppn", "conv", "single"), ("gppn", None, "full"), ("vin", "custom", "single"),
         ("vin", "autodiff", "single"), ("vin", "conv", "single"), ("hypervin", "custom", "single"),
         ("hypervin", "autodiff", "single")]


def planner(model, impl, gate, k, remat):
    cfg = PlannerConfig(model=model, k=k, f=3, l_h=5, l_q=3, gppn_gate=gate, remat=remat)
    module = make_planner(cfg)
    return module if impl is None else dataclasses.replace(module, impl=impl)


def logits_and_grads(module, params, mazes, goals):
    fn = jax.jit(lambda p: (module.apply({"params": p}, mazes, goals),
                            linear_loss_grads(module, p, mazes, goals)),
                 compiler_options=FAST_COMPILE)
    return fn(params)


def assert_same(got, want):
    """Equal up to float32 rounding (XLA may fuse or order a sum differently), relative to
    each array's largest entry."""
    def check(g, w):
        scale = max(1.0, float(np.abs(np.asarray(w, np.float32)).max(initial=0.0)))
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6 * scale)

    jax.tree.map(check, got, want)


# K, remat: K−1 = 5 updates as 2+2 (a scan of two segments) + 1; 3 = 2 + 1 (one segment, then
# the remainder); -1 at K=10: round(√10) = 3, 9 = 3+3+3; 8 > K−1 = 2: one segment of 2.
CASES = [(6, 2), (4, 2), (10, -1), (3, 8)]


@pytest.mark.parametrize("model,impl,gate", FORMS)
def test_remat_gives_the_same_logits_and_gradients(model, impl, gate):
    mazes, goals = inputs("news", batch=2, size=6)
    for k, remat in CASES if model == "gppn" and impl == "custom" else CASES[:1]:
        base = planner(model, impl, gate, k, 0)
        params = init(base, mazes, goals)
        want = logits_and_grads(base, params, mazes, goals)
        got = logits_and_grads(planner(model, impl, gate, k, remat), params, mazes, goals)
        assert_same(got, want)


@pytest.mark.parametrize("k,remat", CASES[1:])
@pytest.mark.parametrize("model", ["vin", "hypervin"])
def test_remat_value_iteration_remainders(model, k, remat):
    """The remaining segment layouts for the autodiff value iteration (VIN "conv" and
    Hyper-VIN; the GPPN custom form runs them all in the test above)."""
    impl = "conv" if model == "vin" else "autodiff"
    mazes, goals = inputs("news", batch=2, size=6)
    base = planner(model, impl, "single", k, 0)
    params = init(base, mazes, goals)
    assert_same(logits_and_grads(planner(model, impl, "single", k, remat), params, mazes,
                                 goals), logits_and_grads(base, params, mazes, goals))


def test_remat_forward_without_gradients_and_intermediates():
    """The gradient-free forward (two chains of mazes) and the kept hidden maps are the same
    with remat; a bfloat16 carry goes through the segment scan too."""
    mazes, goals = inputs("news", batch=4, size=6)
    for dtype in ("float32", "bfloat16"):
        cfg = PlannerConfig(model="gppn", k=6, f=3, l_h=5, dtype=dtype)
        base, remat = make_planner(cfg), make_planner(dataclasses.replace(cfg, remat=2))
        params = init(base, mazes, goals)
        run = jax.jit(lambda m, p, keep: m.apply({"params": p}, mazes, goals,
                                                 return_intermediates=keep),
                      static_argnums=(0, 2), compiler_options=FAST_COMPILE)
        assert_same(run(remat, params, False), run(base, params, False))
        assert_same(run(remat, params, True), run(base, params, True))


def test_checkpointed_steps_counts_every_step_once():
    """A hand count: the carry gains 1 per step and records each segment's length."""
    def run(carry, n):
        total, lengths = carry
        return total + n, lengths * 10 + n  # n steps of +1; the segment's length appended

    for steps, segment, lengths in [(7, 0, 7), (7, 3, 331), (6, 3, 33), (7, 7, 7),
                                    (2, 5, 2), (1, 1, 1), (0, 4, 0)]:
        total, got = checkpointed_steps(run, (jnp.int32(0), jnp.int32(0)), steps, segment)
        assert (int(total), int(got)) == (steps, lengths)


def grad_temp_bytes(module, mazes, goals):
    params = jax.eval_shape(module.init, jax.random.key(0), mazes, goals)["params"]
    grads = jax.jit(lambda p: linear_loss_grads(module, p, mazes, goals),
                    compiler_options=FAST_COMPILE)
    stats = grads.lower(params).compile().memory_analysis()
    if stats is None:
        pytest.fail("this backend gives no memory analysis")
    return stats.temp_size_in_bytes


@pytest.mark.parametrize("module", [GPPN(4, 1, k=9, f=3, l_h=16, impl="custom"),
                                    VIN(4, 1, k=9, f=3, l_h=4, l_q=16, impl="conv")])
def test_remat_lowers_the_gradient_memory(module):
    """K 9 -> 17 adds 8 steps of residuals to the backward pass without remat, but with
    segments of 4 only two segment-start carries (a carry is far smaller than a step's
    residuals); and at K=17 remat needs less memory overall."""
    mazes, goals = jnp.zeros((8, 12, 12)), jnp.zeros((8, 1, 12, 12))
    off, on = ({k: grad_temp_bytes(dataclasses.replace(module, k=k, remat=remat), mazes, goals)
                for k in (9, 17)} for remat in (0, 4))
    assert on[17] - on[9] < 0.25 * (off[17] - off[9]), (on, off)
    assert on[17] < off[17], (on, off)


# ---------------------------------------------------------------- the setting itself


def test_segment_lengths():
    assert [segment_length(0, 20), segment_length(3, 20), segment_length(50, 20)] == [0, 3, 50]
    assert [segment_length(-1, k) for k in (1, 2, 10, 20, 128)] == [1, 1, 3, 4, 11]


@pytest.mark.parametrize("value", [-2, 1.5, True, "2", None])
def test_bad_remat_gets_one_clear_error(value):
    with pytest.raises(ValueError, match=f"remat must be .*got {value!r}"):
        PlannerConfig(remat=value)
    with pytest.raises(ValueError, match="remat must be"):
        segment_length(value, 20)


def test_old_config_without_remat_loads():
    raw = config_to_dict(TrainConfig(planner=PlannerConfig(model="vin", k=7)))
    assert raw["planner"].pop("remat") == 0
    loaded = config_from_dict(raw)
    assert loaded.planner.remat == 0 and loaded.planner.k == 7


def test_cli_flag():
    parser = argparse.ArgumentParser()
    add_training_flags(parser)
    assert configs_from_args(parser.parse_args([]))[0].planner.remat == 0
    assert configs_from_args(parser.parse_args(["--remat", "-1"]))[0].planner.remat == -1


def test_cached_cell_keys_unchanged():
    """The CPU preset's Table 2/3/4 sweeps still hash to the keys their cached cells in
    results_cpu/ were stored under."""
    stored = set()
    for name in ("2d-varying-k", "2d-varying-f", "2d-varying-k-f"):
        result = json.loads((ROOT / "results_cpu" / name / "cpu" / "result.json").read_text())
        stored |= {row["spec"] for row in result["rows"]}
    keys = {rp.spec_key(spec) for spec in rp.kf_grid_specs(rp.scale_of("cpu"))}
    assert keys == {"kf-news-vin-972449f5", "kf-news-gppn-97e990c3"}
    assert keys <= stored
