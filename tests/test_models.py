"""Tests of the planners (jgppn.models): sizes, shapes, init, numerics against plain numpy."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.models import GPPN, VIN, HyperVIN, PlannerConfig, count_params, make_planner
from jgppn.models.common import conv2d_lax, conv2d_pair
from jgppn.worlds.mechanisms import get_mechanism

MECHANISMS = ("news", "moore", "diffdrive")
MODELS = ("vin", "gppn", "hypervin")


def inputs(mechanism: str, batch: int = 2, size: int = 7, seed: int = 0):
    """Random 0/1 mazes [B,S,S] and one-hot goal maps [B,O,S,S] (float32)."""
    rng = np.random.default_rng(seed)
    o = get_mechanism(mechanism).num_orientations
    mazes = (rng.random((batch, size, size)) < 0.7).astype(np.float32)
    goals = np.zeros((batch, o, size, size), np.float32)
    for b in range(batch):
        goals[b, rng.integers(o), rng.integers(1, size - 1), rng.integers(1, size - 1)] = 1.0
    return jnp.asarray(mazes), jnp.asarray(goals)


def init(model, mazes, goals, seed: int = 0, scale: float = 0.3):
    """N(0, scale²) parameters shaped like ``model``'s (so that a zero-initialised kernel
    matters too). Avoids compiling Flax's init, whose threefry draws take seconds here."""
    shapes = jax.eval_shape(model.init, jax.random.key(0), mazes, goals)["params"]
    leaves, tree = jax.tree.flatten(shapes)
    rng = np.random.default_rng(seed)
    return jax.tree.unflatten(
        tree, [jnp.asarray(scale * rng.standard_normal(x.shape), jnp.float32) for x in leaves])


# Tiny models: LLVM optimisation would cost more compile time than the code ever runs.
FAST_COMPILE = {"xla_backend_optimization_level": 0}


@functools.partial(jax.jit, static_argnums=(0,), static_argnames=("return_intermediates",),
                   compiler_options=FAST_COMPILE)
def run(model, params, mazes, goals, return_intermediates=False):
    """Jitted ``model.apply``."""
    return model.apply({"params": params}, mazes, goals,
                       return_intermediates=return_intermediates)


def abstract_params(config: PlannerConfig):
    mazes, goals = inputs(config.mechanism)
    return jax.eval_shape(make_planner(config).init, jax.random.key(0), mazes, goals)["params"]


# ---------------------------------------------------------------- parameter counts


def test_paper_parameter_counts():
    assert count_params(abstract_params(PlannerConfig(model="gppn", f=9))) == 512_701
    assert count_params(abstract_params(PlannerConfig(model="vin", f=5))) == 35_400


def vin_count(a, o, f, l_h, l_q):
    stem = 3 * 3 * (o + 1) * l_h + l_h + l_h * o  # h (bias) and r (no bias)
    return stem + 2 * f * f * o * l_q * o + l_q * o * a * o  # Wq, w, policy


def gppn_count(a, o, f, l_h, gate="single"):
    stem = 3 * 3 * (o + 1) * l_h + l_h + 2 * (9 * l_h * l_h + l_h)  # hid, h0, c0
    if gate == "single":  # conv_x (1 channel, bias) + LSTMCell(1, l_h) with both biases
        rec = f * f * l_h + 1 + 4 * l_h * (1 + l_h + 2)
    else:  # one F×F conv h -> 4·l_h gates, bias
        rec = f * f * l_h * 4 * l_h + 4 * l_h
    return stem + rec + l_h * a * o


@pytest.mark.parametrize("mechanism", MECHANISMS)
@pytest.mark.parametrize("f", [3, 9])
def test_parameter_count_formulas(mechanism, f):
    mech = get_mechanism(mechanism)
    a, o = mech.num_actions, mech.num_orientations
    for gate in ("single", "full"):
        cfg = PlannerConfig(model="gppn", mechanism=mechanism, f=f, gppn_gate=gate)
        assert count_params(abstract_params(cfg)) == gppn_count(a, o, f, 150, gate)
    cfg = PlannerConfig(model="vin", mechanism=mechanism, f=f)
    assert count_params(abstract_params(cfg)) == vin_count(a, o, f, 150, 600)
    # Hyper-VIN: VIN stem + hypernetwork (3×3 conv, then 1×1 to every cell's kernel) + policy.
    cfg = PlannerConfig(model="hypervin", mechanism=mechanism, f=f, l_h=16, l_q=8)
    kernel = f * f * 2 * o * 8 * o
    want = (9 * (o + 1) * 16 + 16 + 16 * o) + (9 * (o + 1) * 16 + 16) + (16 + 1) * kernel \
        + 8 * o * a * o
    assert count_params(abstract_params(cfg)) == want


def test_full_gate_count_documented():
    # NEWS F=9 l_h=150: the ConvLSTM's 81·150·600 gate kernel dominates.
    cfg = PlannerConfig(model="gppn", f=9, gppn_gate="full")
    assert count_params(abstract_params(cfg)) == 7_699_350


# ---------------------------------------------------------------- shapes


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("mechanism", MECHANISMS)
def test_output_shapes(model, mechanism):
    mech = get_mechanism(mechanism)
    a, o = mech.num_actions, mech.num_orientations
    cfg = PlannerConfig(model=model, mechanism=mechanism, k=2, f=3, l_h=4, l_q=3)
    planner = make_planner(cfg)
    for size in (7, 8):
        mazes, goals = inputs(mechanism, size=size)
        params = init(planner, mazes, goals)
        logits, inter = run(planner, params, mazes, goals,
                                      return_intermediates=True)
        assert logits.shape == (2, a, o, size, size) and logits.dtype == jnp.float32
        if model == "gppn":
            assert inter["h"].shape == (2, 2, size, size, 4)
        else:
            assert inter["v"].shape == (2, 2, o, size, size)
        if size == 7:  # the training path (custom backward) must agree with the above
            plain = run(planner, params, mazes, goals)
            np.testing.assert_allclose(plain, logits, rtol=1e-5, atol=1e-6)


def test_make_planner_classes_and_k1():
    mazes, goals = inputs("news")
    for model, cls in (("vin", VIN), ("gppn", GPPN), ("hypervin", HyperVIN)):
        planner = make_planner(PlannerConfig(model=model, k=1, f=3, l_h=4, l_q=3))
        assert isinstance(planner, cls)
        logits, inter = run(planner, init(planner, mazes, goals), mazes, goals,
                            return_intermediates=True)
        assert logits.shape == (2, 4, 1, 7, 7)
        assert next(iter(inter.values())).shape[0] == 1


def test_planners_share_the_planner_fields():
    """The fields every planner has are declared once (PlannerBase, OptimisedPlannerBase);
    each reference module keeps its optimised counterpart's defaults, and the modules' old
    homes still export their public names."""
    from jgppn.models import ReferenceGPPN, ReferenceHyperVIN, ReferenceVIN
    from jgppn.models.common import OptimisedPlannerBase, PlannerBase
    from jgppn.models.gppn import GateWeights, LSTMParams, lstm_update, single_gate_recurrence
    from jgppn.models.gppn_fused import single_gate_recurrence as fused_recurrence
    from jgppn.models.vin import channel_max, value_recurrence
    from jgppn.models.vin_sparse import value_recurrence as sparse_recurrence

    assert single_gate_recurrence is fused_recurrence and value_recurrence is sparse_recurrence
    assert all(callable(x) for x in (GateWeights, LSTMParams, lstm_update, channel_max))
    shared = ["num_actions", "num_orientations", "k", "f", "l_h", "dtype"]

    def defaults(cls):
        return {f.name: f.default for f in dataclasses.fields(cls) if f.init}

    for fast, plain, own in ((GPPN, ReferenceGPPN, {"f": 9, "gate": "single"}),
                             (VIN, ReferenceVIN, {"f": 5, "l_q": 600}),
                             (HyperVIN, ReferenceHyperVIN, {"f": 3, "l_q": 32})):
        assert issubclass(fast, OptimisedPlannerBase) and issubclass(plain, PlannerBase)
        assert not issubclass(plain, OptimisedPlannerBase)
        assert list(defaults(fast))[:len(shared)] == shared
        assert list(defaults(plain))[:len(shared)] == shared
        for name, value in own.items():
            assert defaults(fast)[name] == defaults(plain)[name] == value, (fast, name)
        assert {"unroll": 1, "remat": 0}.items() <= defaults(fast).items()
    assert GPPN(4, 1, 5).k == 5  # positional: A, O, K


def test_bad_input_shapes():
    planner = make_planner(PlannerConfig(model="vin", k=2, f=3, l_h=4, l_q=3))
    mazes, goals = inputs("news")
    params = init(planner, mazes, goals)
    with pytest.raises(ValueError, match="goal_maps"):
        run(planner, params, mazes, goals[:, :, :6, :6])
    with pytest.raises(ValueError, match="mazes"):
        run(planner, params, mazes[0], goals)


# ---------------------------------------------------------------- initialisation


def test_pytorch_style_init():
    cfg = PlannerConfig(model="gppn", f=9)
    mazes, goals = inputs("news", size=5)
    params = jax.jit(make_planner(cfg).init, compiler_options=FAST_COMPILE)(
        jax.random.key(0, impl="rbg"), mazes, goals)
    params = params["params"]
    bound = {"hid": 1 / np.sqrt(2 * 9), "h0": 1 / np.sqrt(150 * 9), "conv_x": 1 / np.sqrt(150 * 81)}
    for name, b in bound.items():
        kernel = np.asarray(params[name]["kernel"])
        assert np.abs(kernel).max() <= b and np.abs(kernel).max() > 0.9 * b
    for name, leaf in params["lstm"].items():
        assert np.abs(leaf).max() <= 1 / np.sqrt(150), name
    assert np.abs(params["lstm"]["w_hh"]).max() > 0.9 / np.sqrt(150)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(params))


def test_vin_value_kernel_starts_at_zero():
    planner = make_planner(PlannerConfig(model="vin", mechanism="diffdrive", k=2, f=3, l_h=4,
                                         l_q=3))
    mazes, goals = inputs("diffdrive")
    params = jax.jit(planner.init, compiler_options=FAST_COMPILE)(
        jax.random.key(0, impl="rbg"), mazes, goals)["params"]
    assert params["w"].shape == (3, 3, 4, 12) and not np.any(params["w"])
    assert np.any(params["q"])


# ---------------------------------------------------------------- numpy references


def np_conv(x, kernel, bias=None):
    """Zero-'same'-padded stride-1 cross-correlation, NHWC x HWIO, in float64."""
    x, kernel = np.asarray(x, np.float64), np.asarray(kernel, np.float64)
    f, p = kernel.shape[0], kernel.shape[0] // 2
    _, s1, s2, _ = x.shape
    xp = np.pad(x, ((0, 0), (p, p), (p, p), (0, 0)))
    out = np.zeros(x.shape[:3] + (kernel.shape[3],))
    for u in range(f):
        for v in range(f):
            out += xp[:, u:u + s1, v:v + s2, :] @ kernel[u, v]
    return out if bias is None else out + np.asarray(bias, np.float64)


def np_sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def np_logits(y, a, o):
    b, s1, s2, _ = y.shape
    return y.reshape(b, s1, s2, a, o).transpose(0, 3, 4, 1, 2)


def np_input(mazes, goals):
    return np.concatenate([np.asarray(mazes)[:, None], np.asarray(goals)], 1).transpose(0, 2, 3, 1)


def np_gppn(p, mazes, goals, k, a, o):
    """The original GPPN forward (PyTorch LSTMCell semantics), written out in numpy:
    -> (logits, hidden maps h1..hK)."""
    p = jax.tree.map(lambda t: np.asarray(t, np.float64), p)
    hid = np_conv(np_input(mazes, goals), p["hid"]["kernel"], p["hid"]["bias"])
    h = np_conv(hid, p["h0"]["kernel"], p["h0"]["bias"])
    c = np_conv(hid, p["c0"]["kernel"], p["c0"]["bias"])
    lstm, hs = p["lstm"], [h]
    for _ in range(k - 1):
        x = np_conv(h, p["conv_x"]["kernel"], p["conv_x"]["bias"])  # [B,S,S,1]
        gates = x @ lstm["w_ih"] + lstm["b_ih"] + h @ lstm["w_hh"] + lstm["b_hh"]
        i, f, g, og = np.split(gates, 4, axis=-1)
        c = np_sigmoid(f) * c + np_sigmoid(i) * np.tanh(g)
        h = np_sigmoid(og) * np.tanh(c)
        hs.append(h)
    return np_logits(h @ p["policy"]["kernel"][0, 0], a, o), np.stack(hs)


def np_vin(p, mazes, goals, k, a, o):
    """The original VIN forward (concat(r, v) conv with concat(Wq, w)), in numpy:
    -> (logits, value maps v1..vK [K,B,O,S,S])."""
    p = jax.tree.map(lambda t: np.asarray(t, np.float64), p)
    h = np_conv(np_input(mazes, goals), p["h"]["kernel"], p["h"]["bias"])
    r = h @ p["r"]["kernel"][0, 0]

    def vmax(q):  # q channel o·l_q + j
        return q.reshape(*q.shape[:3], o, -1).max(-1)

    q = np_conv(r, p["q"])
    vs = [vmax(q)]
    both = np.concatenate([p["q"], p["w"]], axis=2)
    for _ in range(k - 1):
        vs.append(vmax(np_conv(np.concatenate([r, vs[-1]], -1), both)))
    q = np_conv(np.concatenate([r, vs[-1]], -1), both)
    return np_logits(q @ p["policy"]["kernel"][0, 0], a, o), np.stack(vs).transpose(0, 1, 4, 2, 3)


def np_hypervin(p, mazes, goals, k, a, o, f, l_q):
    """Hyper-VIN forward with an explicit per-cell weighted patch sum, in numpy."""
    p = jax.tree.map(lambda t: np.asarray(t, np.float64), p)
    x = np_input(mazes, goals)
    r = np_conv(x, p["h"]["kernel"], p["h"]["bias"]) @ p["r"]["kernel"][0, 0]
    hyper = np.maximum(np_conv(x, p["hyper_hidden"]["kernel"], p["hyper_hidden"]["bias"]), 0)
    w = hyper @ p["hyper_out"]["kernel"][0, 0] + p["hyper_out"]["bias"]
    b, s, _ = np.asarray(mazes).shape
    w = w.reshape(b, s, s, 2, f, f, o, l_q * o)  # [R|V], u, v, c, q-channel
    pad = f // 2

    def local(m, which):  # Σ_{u,v,c} m[i+u-p, j+v-p, c] · W[i, j, which, u, v, c, :]
        mp = np.pad(m, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
        out = np.zeros((b, s, s, l_q * o))
        for u in range(f):
            for v in range(f):
                out += np.einsum("bijc,bijcq->bijq", mp[:, u:u + s, v:v + s],
                                 w[:, :, :, which, u, v])
        return out

    def vmax(q):
        return q.reshape(b, s, s, o, -1).max(-1)

    q_r = local(r, 0)
    v = vmax(q_r)
    for _ in range(k - 1):
        v = vmax(q_r + local(v, 1))
    q = q_r + local(v, 1)
    return np_logits(q @ p["policy"]["kernel"][0, 0], a, o)


# l_h 24 / 48 exceed the stem's patch width 9·(O+1)+1, so conv2d_pair takes its composed path.
# An even batch runs the gradient-free forward as two chains of mazes, an odd one as one.
@pytest.mark.parametrize("mechanism,l_h,batch", [("news", 5, 2), ("news", 24, 2),
                                                 ("news", 5, 3), ("diffdrive", 5, 2),
                                                 ("diffdrive", 48, 2)])
def test_gppn_matches_numpy(mechanism, l_h, batch):
    mech = get_mechanism(mechanism)
    mazes, goals = inputs(mechanism, batch=batch, size=6)
    planner = make_planner(PlannerConfig(model="gppn", mechanism=mechanism, k=4, f=3, l_h=l_h))
    params = init(planner, mazes, goals)
    want, want_h = np_gppn(params, mazes, goals, 4, mech.num_actions, mech.num_orientations)
    np.testing.assert_allclose(run(planner, params, mazes, goals), want, rtol=1e-4, atol=1e-4)
    got, inter = run(planner, params, mazes, goals, return_intermediates=True)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(inter["h"], want_h, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("mechanism,impl,l_h", [("news", "custom", 5), ("news", "custom", 24),
                                                ("diffdrive", "custom", 5),
                                                ("diffdrive", "conv", 5)])
def test_vin_matches_numpy(mechanism, impl, l_h):
    mech = get_mechanism(mechanism)
    a, o = mech.num_actions, mech.num_orientations
    mazes, goals = inputs(mechanism, size=6)
    planner = VIN(a, o, k=4, f=3, l_h=l_h, l_q=3, impl=impl)
    params = init(planner, mazes, goals)
    want, want_v = np_vin(params, mazes, goals, 4, a, o)
    np.testing.assert_allclose(run(planner, params, mazes, goals), want,
                               rtol=1e-4, atol=1e-4)
    got, inter = run(planner, params, mazes, goals, return_intermediates=True)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(inter["v"], want_v, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("hyper_kernel", [3, 1])
def test_hypervin_matches_numpy(hyper_kernel):
    mech = get_mechanism("diffdrive")
    a, o = mech.num_actions, mech.num_orientations
    mazes, goals = inputs("diffdrive", size=6)
    planner = make_planner(PlannerConfig(model="hypervin", mechanism="diffdrive", k=3, f=3,
                                         l_h=5, l_q=2, hyper_kernel=hyper_kernel))
    params = init(planner, mazes, goals)
    assert params["hyper_hidden"]["kernel"].shape == (hyper_kernel, hyper_kernel, o + 1, 5)
    want = np_hypervin(params, mazes, goals, 3, a, o, 3, 2)
    np.testing.assert_allclose(run(planner, params, mazes, goals), want,
                               rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------- gradients of the fast paths


@pytest.mark.parametrize("f1,f2,ci,c", [(3, 3, 2, 30), (3, 1, 5, 60), (1, 3, 2, 8),
                                        (3, 3, 2, 12), (5, 3, 1, 4)])
def test_conv2d_pair_matches_two_convs(f1, f2, ci, c):
    """Both paths (composed when 9·ci+1 < c, else two convs) against two numpy convs, and
    their gradients against autodiff through two lax convolutions; x is non-zero on the
    border, where the composition must still leave the middle map zero off the grid."""
    keys = jax.random.split(jax.random.key(f1 * 100 + c), 4)
    x = jax.random.normal(keys[0], (2, 6, 7, ci))
    k1 = jax.random.normal(keys[1], (f1, f1, ci, c))
    b1 = jax.random.normal(keys[2], (c,))
    k2 = jax.random.normal(keys[3], (f2, f2, c, 3)) / c
    want = np_conv(np_conv(x, k1, b1), k2)
    got = conv2d_pair(x, k1, b1, k2, jnp.float32)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)

    weights = jnp.cos(jnp.arange(want.size, dtype=jnp.float32)).reshape(want.shape)

    def loss(conv_pair, k1, b1, k2):
        return jnp.sum(conv_pair(k1, b1, k2) * weights)

    def by_lax(k1, b1, k2):
        return conv2d_lax(conv2d_lax(x, k1) + b1, k2)

    fast = jax.grad(functools.partial(loss, lambda *w: conv2d_pair(x, *w, jnp.float32)),
                    argnums=(0, 1, 2))(k1, b1, k2)
    slow = jax.grad(functools.partial(loss, by_lax), argnums=(0, 1, 2))(k1, b1, k2)
    for g_fast, g_slow in zip(fast, slow, strict=True):
        np.testing.assert_allclose(g_fast, g_slow, rtol=1e-4, atol=1e-3)


def linear_loss_grads(planner, params, mazes, goals):
    """Gradient of a fixed pseudo-random linear function of the logits."""
    def loss(p):
        out = planner.apply({"params": p}, mazes, goals)
        return jnp.sum(out * jnp.sin(jnp.arange(out.size, dtype=jnp.float32)).reshape(out.shape))

    return jax.grad(loss)(params)


loss_grads = jax.jit(linear_loss_grads, static_argnums=(0,), compiler_options=FAST_COMPILE)


@pytest.mark.parametrize("k", [2, 4])
def test_gppn_custom_backward_matches_autodiff(k):
    mazes, goals = inputs("news", size=6)
    fast = GPPN(4, 1, k=k, f=3, l_h=6)
    params = init(fast, mazes, goals)
    want = loss_grads(dataclasses.replace(fast, impl="conv"), params, mazes, goals)
    jax.tree.map(lambda g, w: np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-4),
                 loss_grads(fast, params, mazes, goals), want)


def test_gppn_forward_same_with_and_without_gradients():
    """The gradient-free forward (two chains of mazes, no saves) gives the differentiated
    forward's logits."""
    mazes, goals = inputs("news", batch=4, size=6)
    fast = GPPN(4, 1, k=4, f=3, l_h=6)
    params = init(fast, mazes, goals)
    logits_vjp = jax.jit(lambda p: jax.vjp(lambda q: fast.apply({"params": q}, mazes, goals),
                                           p)[0], compiler_options=FAST_COMPILE)(params)
    np.testing.assert_allclose(run(fast, params, mazes, goals), logits_vjp, rtol=1e-6,
                               atol=1e-6)


@pytest.mark.parametrize("mechanism", ["news", "diffdrive"])
def test_vin_custom_backward_matches_autodiff(mechanism):
    mech = get_mechanism(mechanism)
    mazes, goals = inputs(mechanism, size=6)
    fast = VIN(mech.num_actions, mech.num_orientations, k=3, f=3, l_h=6, l_q=4)
    params = init(fast, mazes, goals)
    want = loss_grads(dataclasses.replace(fast, impl="conv"), params, mazes, goals)
    jax.tree.map(lambda g, w: np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-4),
                 loss_grads(fast, params, mazes, goals), want)


@pytest.mark.parametrize("mechanism", ["news", "diffdrive"])
def test_hypervin_custom_backward_matches_autodiff(mechanism):
    """The hand-written backward pass (one channel per max, gathered kernel columns, one
    contraction over the steps) against JAX's through the same forward, K=4: three maxes
    after v¹, and an 8 x 8 maze whose cells all get their own kernels."""
    mech = get_mechanism(mechanism)
    mazes, goals = inputs(mechanism, size=8)
    fast = HyperVIN(mech.num_actions, mech.num_orientations, k=4, f=3, l_h=6, l_q=5,
                    impl="custom")
    params = init(fast, mazes, goals)
    want = loss_grads(dataclasses.replace(fast, impl="autodiff"), params, mazes, goals)
    got = loss_grads(fast, params, mazes, goals)
    for path, w in jax.tree_util.tree_leaves_with_path(want):
        g = functools.reduce(lambda t, k: t[k.key], path, got)
        assert float(np.abs(w).max()) > 0, jax.tree_util.keystr(path)
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5 * float(np.abs(w).max()),
                                   err_msg=jax.tree_util.keystr(path))


@pytest.mark.parametrize("model", ["vin", "hypervin"])
def test_custom_backward_under_vmap(model):
    """Training many seeds at once vmaps the hand-written backward pass (VIN's has the
    gathers and scatter-adds, Hyper-VIN's gathers and one-hot cotangents; GPPN's is only dots
    and elementwise maths)."""
    planner = make_planner(PlannerConfig(model=model, k=3, f=3, l_h=6, l_q=4))
    mazes, goals = inputs("news", size=6)
    seeds = [init(planner, mazes, goals, seed=s) for s in (1, 2)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *seeds)
    batched = jax.jit(jax.vmap(lambda p: linear_loss_grads(planner, p, mazes, goals)),
                      compiler_options=FAST_COMPILE)(stacked)
    for i, params in enumerate(seeds):
        jax.tree.map(lambda b, w, i=i: np.testing.assert_allclose(b[i], w, rtol=1e-4, atol=1e-5),
                     batched, loss_grads(planner, params, mazes, goals))


# ---------------------------------------------------------------- numerics and properties


@pytest.mark.parametrize("model", MODELS)
def test_bfloat16_close_to_float32(model):
    cfg = PlannerConfig(model=model, k=3, f=3, l_h=16, l_q=8)
    mazes, goals = inputs("news", size=8)
    params = init(make_planner(cfg), mazes, goals)
    ref = run(make_planner(cfg), params, mazes, goals)
    low = run(make_planner(dataclasses.replace(cfg, dtype="bfloat16")), params, mazes, goals)
    assert low.dtype == jnp.float32
    scale = float(jnp.abs(ref).max())
    assert float(jnp.abs(low - ref).max()) < 0.05 * scale
    if model == "hypervin":
        return
    grads = loss_grads(make_planner(dataclasses.replace(cfg, dtype="bfloat16")), params, mazes,
                       goals)
    assert all(g.dtype == jnp.float32 and np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))


@pytest.mark.parametrize("model", MODELS)
def test_unroll_does_not_change_logits(model):
    cfg = PlannerConfig(model=model, k=4, f=3, l_h=6, l_q=4)
    mazes, goals = inputs("news")
    params = init(make_planner(cfg), mazes, goals)
    base = run(make_planner(cfg), params, mazes, goals)
    unrolled = run(make_planner(dataclasses.replace(cfg, unroll=4)), params, mazes,
                                                                      goals)
    np.testing.assert_allclose(unrolled, base, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("model,radius", [("gppn", 1 + 1 + 2), ("vin", 1 + 3), ("hypervin", 1 + 3)])
def test_translation_equivariance(model, radius):
    """Shifting a pattern inside a blank grid shifts the logits, away from the borders.

    radius = how far the zero padding's influence travels: 3×3 stem convs (+1 each) and F//2
    per recurrent conv (GPPN K=3 F=3: 2 convs; VIN/Hyper-VIN K=2 F=3: 3 q-convs).
    """
    size, dy, dx = 20, 2, 3
    cfg = PlannerConfig(model=model, k=3 if model == "gppn" else 2, f=3, l_h=6, l_q=4)
    rng = np.random.default_rng(3)
    mazes = np.zeros((1, size, size), np.float32)
    goals = np.zeros((1, 1, size, size), np.float32)
    mazes[0, 8:12, 7:11] = rng.random((4, 4)) < 0.6
    goals[0, 0, 9, 9] = 1.0
    shifted_m = np.roll(mazes, (dy, dx), axis=(1, 2))
    shifted_g = np.roll(goals, (dy, dx), axis=(2, 3))
    planner = make_planner(cfg)
    params = init(planner, jnp.asarray(mazes), jnp.asarray(goals))
    out = run(planner, params, jnp.asarray(mazes), jnp.asarray(goals))
    out_s = run(planner, params, jnp.asarray(shifted_m), jnp.asarray(shifted_g))
    lo, hi = radius, size - radius - max(dy, dx)
    np.testing.assert_allclose(out_s[..., lo + dy:hi + dy, lo + dx:hi + dx],
                               out[..., lo:hi, lo:hi], rtol=1e-5, atol=1e-5)
    # ...and the borders do differ from the interior (padding matters), so the window is real.
    assert not np.allclose(out[..., 0, 0], out[..., size // 2 - 6, size // 2 - 6])


def test_goal_changes_policy():
    planner = make_planner(PlannerConfig(model="gppn", k=3, f=3, l_h=6))
    mazes, goals = inputs("news", batch=1)
    params = init(planner, mazes, goals)
    moved = jnp.roll(goals, 2, axis=-1)
    assert not np.allclose(run(planner, params, mazes, goals),
                           run(planner, params, mazes, moved))


# ---------------------------------------------------------------- config validation


@pytest.mark.parametrize("kwargs,needle", [
    (dict(f=4), "f=4"),
    (dict(f=0), "0"),
    (dict(k=0), "k must be"),
    (dict(l_h=0), "l_h"),
    (dict(l_q=-3), "-3"),
    (dict(unroll=0), "unroll"),
    (dict(model="lstm"), "'lstm'"),
    (dict(mechanism="hex"), "'hex'"),
    (dict(dtype="float16"), "'float16'"),
    (dict(gppn_gate="double"), "'double'"),
    (dict(k=2.5), "2.5"),
])
def test_config_validation(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        PlannerConfig(**kwargs)


def test_config_defaults_and_properties():
    cfg = PlannerConfig()
    assert (cfg.model, cfg.k, cfg.f, cfg.l_h, cfg.l_q, cfg.gppn_gate, cfg.dtype) == (
        "gppn", 20, 9, 150, 600, "single", "float32")
    assert (cfg.num_actions, cfg.num_orientations) == (4, 1)
    assert PlannerConfig(mechanism="diffdrive").num_orientations == 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.k = 3
