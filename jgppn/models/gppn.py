"""Gated Path Planning Network (Lee, Parisotto et al. 2018).

Gate "single" (the paper's experiments and the authors' code): the maze enters only through
h0/c0; each of the K−1 recurrent steps feeds x = ConvF×F(h → 1 channel) into a PyTorch-style
LSTMCell (input size 1, hidden l_h) applied at every cell independently. Gate "full": a ConvLSTM
whose 4 gates all come from one ConvF×F(h → 4·l_h) (+ bias), i.e. full input gating.

LSTM gate order along the 4·l_h axis is PyTorch's (i, f, g, o); both PyTorch bias vectors
(``b_ih``, ``b_hh``) are kept so parameter counts match. Weights are stored input-major
(``w_ih [1, 4·l_h]``, ``w_hh [l_h, 4·l_h]``), the transpose of PyTorch's layout.
Logit channel ``a·O + o`` (action-major) is reshaped to ``[B, A, O, S, S]``.

K: K hidden maps h¹..h^K, h¹ = h0 from the stem and K−1 LSTM updates, as in the original.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jgppn.models.common import (
    Conv,
    conv2d,
    conv2d_lax,
    conv2d_pair,
    dense,
    planner_inputs,
    shift_scatter,
    shift_sum,
    to_logits,
    uniform_init,
)
from jgppn.models.config import module_impl
from jgppn.models.remat import checkpointed_steps, segment_length


class LSTMParams(nn.Module):
    """PyTorch LSTMCell parameters, all U(±1/√hidden): returns (w_ih, w_hh, b_ih, b_hh)."""

    in_features: int
    hidden: int

    @nn.compact
    def __call__(self):
        init = uniform_init(1.0 / math.sqrt(self.hidden))
        g = 4 * self.hidden
        return (self.param("w_ih", init, (self.in_features, g)),
                self.param("w_hh", init, (self.hidden, g)),
                self.param("b_ih", init, (g,)),
                self.param("b_hh", init, (g,)))


def lstm_update(gates, c, dt=jnp.float32):
    """PyTorch LSTMCell nonlinearity: gates [..., 4L] (i,f,g,o), c [..., L] -> (h' dt, c')."""
    i, f, g, o = jnp.split(gates, 4, axis=-1)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    return (jax.nn.sigmoid(o) * jnp.tanh(c)).astype(dt), c


class GateWeights(NamedTuple):
    """Weights of the single-gate recurrence, prepared for the fused matmul.

    ``w [l_h, 4·l_h + F·F]`` (compute dtype) is ``[w_hh | taps]`` with
    ``taps[:, u·F+v] = conv_x kernel[u, v, :, 0]``; ``w_ih``/``bias`` ``[4·l_h]`` (bias =
    b_ih + b_hh) and ``b_x`` ``[1]`` are float32.
    """

    w: jax.Array
    w_ih: jax.Array
    bias: jax.Array
    b_x: jax.Array


def _pad_to(x, axis: int, multiple: int):
    """Zero-pad ``x`` along ``axis`` to a multiple of ``multiple``.

    XLA:CPU's matmuls are faster when the output width is a multiple of 32 (measured in
    experiments/PERFORMANCE.md), so the recurrence's weights get zero columns that its
    outputs then ignore.
    """
    pad = -x.shape[axis] % multiple
    if pad == 0:
        return x
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, pad)
    return jnp.pad(x, widths)


def _project(h, wts: GateWeights, grid):
    """h [N,l_h] -> (z [N,≥4·l_h+F·F] = h·w, x [N,1] = ConvF×F(h) + b_x), float32.

    z keeps the zero columns of the padded weight (slicing them off costs a copy of z);
    consumers read its first 4·l_h (gates) and next F·F (taps) columns.
    """
    g4, cols = wts.w_ih.shape[0], wts.w.shape[1]
    z = dense(h, _pad_to(wts.w, 1, 32))
    taps = z[:, g4:cols].reshape(*grid, -1)
    return z, shift_sum(taps).reshape(-1, 1) + wts.b_x


# Per-gate constants: act = s·tanh(s·a) + b is σ(a) = ½·tanh(a/2) + ½ for i, f, o and tanh(a)
# for g, one tanh per element (XLA:CPU runs tanh faster than the logistic's exp and divide;
# experiments/PERFORMANCE.md).
_GATE_SCALE = np.array([0.5, 0.5, 1.0, 0.5], np.float32)[:, None]
_GATE_SHIFT = np.array([0.5, 0.5, 0.0, 0.5], np.float32)[:, None]


def _activations(z, x, wts: GateWeights):
    """Gate activations (σ(i), σ(f), tanh(g), σ(o)) [N,4,l_h] from the projection of h.

    One expression over [N, 4, l_h] (one fused loop) for the backward pass, whose adjoint
    uses each activation more than once.
    """
    n, g4 = z.shape[0], wts.w_ih.shape[0]
    a = z[:, :g4] + x * wts.w_ih + wts.bias
    return _GATE_SCALE * jnp.tanh(_GATE_SCALE * a.reshape(n, 4, -1)) + _GATE_SHIFT


def _gates(z, x, wts: GateWeights):
    """:func:`_activations` as four [N,l_h] arrays, each from its own columns of z.

    For the forward pass: the cell then fuses with them instead of reading back a stored
    [N, 4, l_h] (faster: experiments/PERFORMANCE.md).
    """
    lh = wts.w_ih.shape[0] // 4
    a = [z[:, k * lh:(k + 1) * lh] + x * wts.w_ih[k * lh:(k + 1) * lh]
         + wts.bias[k * lh:(k + 1) * lh] for k in range(4)]
    return tuple(s * jnp.tanh(s * ak) + b
                 for ak, s, b in zip(a, _GATE_SCALE[:, 0], _GATE_SHIFT[:, 0], strict=True))


def _cell(act, c):
    """LSTMCell update from gate activations (i, f, g, o): -> (h', c', tanh(c')), float32."""
    c = act[1] * c + act[0] * act[2]
    t = jnp.tanh(c)
    return act[3] * t, c, t


def _cell_bwd(act, c_prev, t, dh, dc):
    """Adjoint of :func:`_cell` ∘ gate nonlinearities: -> (da [N,4·l_h], dc_prev)."""
    i, f, g, o = (act[:, k].astype(jnp.float32) for k in range(4))
    t = t.astype(jnp.float32)
    dc = dc + dh * o * (1.0 - t * t)
    da = jnp.concatenate([dc * g * i * (1.0 - i), dc * c_prev * f * (1.0 - f),
                          dc * i * (1.0 - g * g), dh * t * o * (1.0 - o)], axis=-1)
    return da, dc * f


def _augment(h, x, dt):
    """[h^T; 1; x^T] [l_h+2, N]: one dot with it gives the w_hh, bias and w_ih gradients."""
    return jnp.concatenate([h.T, jnp.ones((1, h.shape[0]), dt), x.T.astype(dt)], axis=0)


def _update(z, x, c, wts: GateWeights, grid, dt):
    """One LSTM update from the projection (z, x) of h and c: -> (z', x', c', h')."""
    h, c, _ = _cell(_gates(z, x, wts), c)
    h = h.astype(dt)
    return (*_project(h, wts, grid), c, h)


def _recurrence_fwd(h0, c0, wts: GateWeights, steps, grid, dt, unroll):
    """``steps`` ≥ 1 LSTM updates from (h0, c0) [N,l_h]: -> ((h, c), saved for the backward).

    The scan carry holds the projection (z, x) of h (next to h and c), so that each body ends
    with the matmul and its outputs are materialised between iterations (otherwise XLA fuses
    the F·F tap sum into the LSTM's elementwise loop and recomputes it for every channel).
    Saved per step are buffers that exist anyway (the gate part of z, c), so saving is a copy,
    plus [h^T; 1; x^T] for the weight-gradient dot; the backward recomputes the activations.
    """
    g4 = wts.w_ih.shape[0]

    def body(carry, _):
        z, x, c, h = carry
        saved = (z[:, :g4], c, _augment(h, x, dt))
        return _update(z, x, c, wts, grid, dt), saved

    z, x = _project(h0, wts, grid)
    (z, x, c, h), saved = jax.lax.scan(body, (z, x, c0, h0), None, length=steps - 1,
                                       unroll=unroll)
    h_out, c_out, _ = _cell(_gates(z, x, wts), c)
    last = (z[:, :g4], c, _augment(h, x, dt))
    return (h_out.astype(dt), c_out), (saved, last, c_out, wts)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5, 6))
def single_gate_recurrence(h0, c0, wts: GateWeights, steps: int, grid: tuple, dt, unroll: int):
    """(h dt, c float32) [N,l_h] after ``steps`` single-gate GPPN updates of h0, c0 [N,l_h];
    grid = (B, S, S). (c is returned so that segments of updates can be chained, see
    ``GPPN.remat``.)

    Same maths as autodiff through the forward, with a hand-written backward pass: one reverse
    scan whose matmuls are all in [M,K]x[K,N] form (on CPU XLA runs transposed-operand bf16
    dots as slow float32 ones) and whose per-step elementwise work is a few fused passes.
    Without differentiation (evaluation) it runs :func:`_recurrence_primal`, which saves
    nothing for a backward pass.
    """
    return _recurrence_primal(h0, c0, wts, steps, grid, dt, unroll)


# On CPU, the mazes of a forward pass without gradients (evaluation) run as this many
# independent chains when the batch divides: one chain's gate maths overlaps the other's
# matmul (measured in experiments/PERFORMANCE.md). The training forward, whose saves for the
# backward pass already overlap its matmul, keeps one chain, and so do accelerators (half-size
# kernels, twice as many).
CPU_EVAL_CHAINS = 2


def _recurrence_primal(h0, c0, wts: GateWeights, steps, grid, dt, unroll):
    """:func:`_recurrence_fwd`'s (h, c), saving nothing (the same values: rows are
    independent)."""
    chains = CPU_EVAL_CHAINS if jax.default_backend() == "cpu" else 1
    chains = chains if grid[0] % chains == 0 else 1
    chain_grid = (grid[0] // chains, *grid[1:])

    def body(carry, _):
        return tuple(_update(z, x, c, wts, chain_grid, dt)[:3] for z, x, c in carry), None

    init = tuple((*_project(h, wts, chain_grid), c)
                 for h, c in zip(jnp.split(h0, chains), jnp.split(c0, chains), strict=True))
    carry, _ = jax.lax.scan(body, init, None, length=steps - 1, unroll=unroll)
    out = [_cell(_gates(z, x, wts), c)[:2] for z, x, c in carry]
    return (jnp.concatenate([h.astype(dt) for h, _ in out]),
            jnp.concatenate([c for _, c in out]))


def _recurrence_vjp_fwd(h0, c0, wts, steps, grid, dt, unroll):
    return _recurrence_fwd(h0, c0, wts, steps, grid, dt, unroll)


def _recurrence_vjp_bwd(steps, grid, dt, unroll, saved, cotangents):
    dh, dc_out = cotangents
    saved_mid, last, c_out, wts = saved
    lh, g4 = dh.shape[1], wts.w_ih.shape[0]
    f = math.isqrt(wts.w.shape[1] - g4)
    ff = f * f
    # da @ [w_hh^T | w_ih] gives dh's w_hh part and dx together; zero columns and rows pad
    # the dots to fast widths (see _pad_to).
    wa_t = _pad_to(jnp.concatenate([wts.w[:, :g4].T, wts.w_ih[:, None].astype(dt)], axis=1),
                   1, 32)
    taps_t = _pad_to(wts.w[:, g4:].T, 0, 8)

    def step(carry, xs):
        """Adjoint of one cell + the projection of its input h; c is the cell's output."""
        dh, dc, c, acc = carry
        z, c_prev, aug = xs
        act = _activations(z, aug[lh + 1][:, None].astype(jnp.float32), wts)
        da, dc = _cell_bwd(act, c_prev, jnp.tanh(c), dh.astype(jnp.float32), dc)
        da = da.astype(dt)
        y = dense(da, wa_t)
        dx = y[:, lh:lh + 1]
        dtaps = shift_scatter(dx.reshape(*grid, 1), f).reshape(dx.shape[0], -1).astype(dt)
        dtaps = _pad_to(dtaps, 1, 8)
        grads = (dense(aug, da), dense(aug, dtaps), jnp.sum(dx).reshape(1))
        acc = grads if acc is None else jax.tree.map(jnp.add, acc, grads)
        return (y[:, :lh] + dense(dtaps, taps_t), dc, c_prev, acc), None

    carry, _ = step((dh, dc_out.astype(jnp.float32), c_out, None), last)
    (dh, dc, _, acc), _ = jax.lax.scan(step, carry, saved_mid, reverse=True, unroll=unroll)
    g_gates, g_taps, db_x = acc
    dw = jnp.concatenate([g_gates[:lh], g_taps[:lh, :ff]], axis=1).astype(wts.w.dtype)
    return dh.astype(dt), dc, GateWeights(dw, g_gates[lh + 1], g_gates[lh], db_x)


single_gate_recurrence.defvjp(_recurrence_vjp_fwd, _recurrence_vjp_bwd)


class GPPN(nn.Module):
    """GPPN planner: ``apply({'params': p}, mazes [B,S,S], goal_maps [B,O,S,S])`` -> [B,A,O,S,S].

    With ``return_intermediates=True`` also returns ``{"h": [K,B,S,S,l_h]}`` (float32, h0 first).

    ``impl`` picks how the recurrence is computed (same maths, speed only; see
    ``PlannerConfig.impl``): "auto" (default) is "custom" on CPU and "conv" elsewhere
    (:func:`~jgppn.models.config.resolve_impl`, at trace time). Single gate: "custom": the
    one-channel F×F conv shares a matmul with ``h·w_hh`` (per-tap projections, then a shifted
    sum) and the backward pass is hand-written; "autodiff": the same forward, differentiated
    by JAX; "conv": the textbook form (``lax.conv_general_dilated`` for x plus a separate
    ``h·w_hh`` dot), differentiated by JAX. Full gate (always differentiated by JAX): the
    F×F gate conv as a patch matmul (:func:`~jgppn.models.common.conv2d`) for "custom" and
    "autodiff", by ``lax.conv_general_dilated`` for "conv". The stem (a composed conv pair)
    and the 1×1 policy are the same in every form. "reference" is
    :class:`jgppn.models.reference.ReferenceGPPN`, which ``make_planner`` builds.

    ``remat`` (memory only, see :mod:`jgppn.models.remat`): 0 off; n ≥ 1 runs the K−1 updates
    as segments of n (the last one shorter when n does not divide K−1), each under
    ``jax.checkpoint``, so the backward pass keeps only (h, c) at each segment's start; -1
    uses n = round(√K). With every ``impl`` and both gates a segment is a call of the same
    recurrence on fewer steps: for "custom" each segment is one :func:`single_gate_recurrence`,
    whose hand-written backward pass then runs per segment on residuals that its forward
    recomputes just before; for "autodiff"/"conv" and the full gate JAX differentiates each
    segment's scan. ``return_intermediates`` (no gradients taken) ignores ``remat``.
    """

    num_actions: int
    num_orientations: int
    k: int = 20
    f: int = 9
    l_h: int = 150
    gate: str = "single"
    dtype: jnp.dtype = jnp.float32
    unroll: int = 1
    impl: str = "auto"
    remat: int = 0

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False):
        o, lh, dt = self.num_orientations, self.l_h, self.dtype
        x = planner_inputs(mazes, goal_maps, o, dt)
        grid = x.shape[:3]
        # h0 and c0 both read hid = Conv3x3(x): one conv pair, the two kernels side by side.
        k_hid, b_hid = Conv(lh, 3, o + 1, name="hid").weights()
        k_h0, b_h0 = Conv(lh, 3, lh, name="h0").weights()
        k_c0, b_c0 = Conv(lh, 3, lh, name="c0").weights()
        hc = conv2d_pair(x, k_hid, b_hid, jnp.concatenate([k_h0, k_c0], axis=-1), dt)
        h0 = (hc[..., :lh] + b_h0).astype(dt).reshape(-1, lh)
        c0 = (hc[..., lh:] + b_c0).reshape(-1, lh)

        if self.gate == "single":
            h, mid = self._single_gate(h0, c0, grid, return_intermediates)
        else:
            h, mid = self._full_gate(h0, c0, grid, return_intermediates)
        pi = Conv(self.num_actions * o, 1, lh, use_bias=False, dtype=dt, name="policy")
        logits = to_logits(pi(h.reshape(*grid, lh)), self.num_actions, o)
        if not return_intermediates:
            return logits
        hs = [h0[None]] + ([mid, h[None]] if self.k > 1 else [])
        hs = jnp.concatenate(hs, axis=0).reshape(-1, *grid, lh)
        return logits, {"h": hs.astype(jnp.float32)}

    def _single_gate(self, h0, c0, grid, keep):
        """K−1 single-gate updates of h0, c0 [N,l_h]: -> (h, h1..h_{K-2} [K−2,N,l_h] | None)."""
        f, lh, dt, steps = self.f, self.l_h, self.dtype, self.k - 1
        k_x, b_x = Conv(1, f, lh, name="conv_x").weights()
        w_ih, w_hh, b_ih, b_hh = LSTMParams(1, lh, name="lstm")()
        impl = module_impl(self.impl)
        if steps == 0:
            return h0, None
        if impl == "conv":
            w_hh, k_x = w_hh.astype(dt), k_x.astype(dt)

            def project(h):
                x = conv2d_lax(h.reshape(*grid, lh), k_x).reshape(-1, 1) + b_x
                return dense(h, w_hh), x

            def cell(proj, c):
                return lstm_update(proj[0] + proj[1] * w_ih[0] + b_ih + b_hh, c, dt)

            return self._recurrence(project, cell, h0, c0, steps, keep)

        taps = k_x.reshape(f * f, lh).T  # taps[:, u·F+v] = k_x[u, v, :, 0]
        wts = GateWeights(jnp.concatenate([w_hh, taps], axis=1).astype(dt), w_ih[0],
                          b_ih + b_hh, b_x)
        if keep:  # the forward pass alone, keeping the hidden maps
            (h, _), saved = _recurrence_fwd(h0, c0, wts, steps, grid, dt, self.unroll)
            (*_, augs), (*_, aug_last), _, _ = saved  # augs hold h0..h_{K-2} transposed
            return h, jnp.swapaxes(jnp.concatenate([augs, aug_last[None]])[1:, :lh], 1, 2)
        if impl == "custom":
            def run(hc, n):
                return single_gate_recurrence(*hc, wts, n, grid, dt, self.unroll)

            segment = segment_length(self.remat, self.k)
            return checkpointed_steps(run, (h0, c0), steps, segment)[0], None

        def project(h):
            return _project(h, wts, grid)

        def cell(proj, c):
            h, c, _ = _cell(_gates(*proj, wts), c)
            return h.astype(dt), c

        return self._recurrence(project, cell, h0, c0, steps, keep)

    def _full_gate(self, h0, c0, grid, keep):
        """K−1 ConvLSTM updates (all 4 gates from ConvF×F(h)); same outputs as _single_gate."""
        lh, dt = self.l_h, self.dtype
        k_g, b_g = Conv(4 * lh, self.f, lh, name="gates").weights()
        k_g = k_g.astype(dt)
        conv = conv2d_lax if module_impl(self.impl) == "conv" else conv2d
        if self.k == 1:
            return h0, None

        def project(h):
            return conv(h.reshape(*grid, lh), k_g).reshape(-1, 4 * lh) + b_g

        def cell(pre, c):
            return lstm_update(pre, c, dt)

        return self._recurrence(project, cell, h0, c0, self.k - 1, keep)

    def _recurrence(self, project, cell, h0, c0, steps, keep):
        """:func:`_autodiff_recurrence`'s (h, h1..h_{steps-1} if ``keep`` else None), its
        updates checkpointed per ``self.remat`` when the hidden maps are not kept."""
        if keep:
            h, _, mid = _autodiff_recurrence(project, cell, h0, c0, steps, self.unroll, True)
            return h, mid

        def run(hc, n):
            return _autodiff_recurrence(project, cell, *hc, n, self.unroll, False)[:2]

        segment = segment_length(self.remat, self.k)
        return checkpointed_steps(run, (h0, c0), steps, segment)[0], None


def _autodiff_recurrence(project, cell, h0, c0, steps, unroll, keep):
    """``steps`` ≥ 1 updates ``h, c = cell(project(h), c)`` as one scan (see _recurrence_fwd
    for why the carry is the projection): -> (h, c, stacked h1..h_{steps-1} or None)."""
    def body(carry, _):
        proj, c = carry
        h, c = cell(proj, c)
        return (project(h), c), (h if keep else None)

    (proj, c), mid = jax.lax.scan(body, (project(h0), c0), None, length=steps - 1,
                                  unroll=unroll)
    return (*cell(proj, c), mid)
