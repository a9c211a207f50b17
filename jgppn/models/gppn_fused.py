"""GPPN's single-gate recurrence, fused for speed (``impl`` "custom" and "autodiff").

The maths is :class:`~jgppn.models.gppn.GPPN`'s single-gate update (the paper's eq. 3 with a
one-channel input): for k = 2..K, at every cell,

    x = ConvF×F(h^(k−1) → 1) + b_x
    a = x·W_ih + b_ih + h^(k−1)·W_hh + b_hh                      [4·l_h], gates (i, f, g, o)
    c^(k) = σ(a_f)·c^(k−1) + σ(a_i)·tanh(a_g),   h^(k) = σ(a_o)·tanh(c^(k))

with h, c [N = B·S·S, l_h]. What this module changes is only how it is computed:

- the one-channel F×F conv shares one matmul with ``h·W_hh``: ``z = h·[W_hh | taps]`` gives
  the gates' h part and F·F per-offset projections of h, which a shifted sum
  (:func:`~jgppn.models.common.shift_sum`) turns into x (:func:`fused_project`);
- the weights are zero-padded to matmul widths that XLA:CPU runs fast (:func:`_pad_to`);
- σ is computed as ½·tanh(a/2) + ½, one tanh per gate (:data:`_GATE_SCALE`);
- :func:`single_gate_recurrence` has a hand-written backward pass (a custom VJP), and its
  evaluation forward runs the mazes as :data:`CPU_EVAL_CHAINS` independent chains on CPU.

The measurements behind each choice are in experiments/bench/PERFORMANCE.md. The model itself, its
parameters and the readable ``impl="conv"`` form are in :mod:`jgppn.models.gppn`.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.models.common import dense, shift_scatter, shift_sum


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
    experiments/bench/PERFORMANCE.md), so the recurrence's weights get zero columns that its
    outputs then ignore.
    """
    pad = -x.shape[axis] % multiple
    if pad == 0:
        return x
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, pad)
    return jnp.pad(x, widths)


def fused_project(h, wts: GateWeights, grid):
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
# experiments/bench/PERFORMANCE.md).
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
    [N, 4, l_h] (faster: experiments/bench/PERFORMANCE.md).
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
    return (*fused_project(h, wts, grid), c, h)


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

    z, x = fused_project(h0, wts, grid)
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
# matmul (measured in experiments/bench/PERFORMANCE.md). The training forward, whose saves for the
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

    init = tuple((*fused_project(h, wts, chain_grid), c)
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


def gate_weights(k_x, b_x, w_ih, w_hh, b_ih, b_hh, dt) -> GateWeights:
    """:class:`GateWeights` from GPPN's parameters: the ``conv_x`` kernel k_x [F,F,l_h,1] and
    bias b_x [1], the LSTMCell's w_ih [1,4·l_h], w_hh [l_h,4·l_h], b_ih, b_hh [4·l_h]."""
    f, lh = k_x.shape[0], k_x.shape[2]
    taps = k_x.reshape(f * f, lh).T  # taps[:, u·F+v] = k_x[u, v, :, 0]
    return GateWeights(jnp.concatenate([w_hh, taps], axis=1).astype(dt), w_ih[0],
                       b_ih + b_hh, b_x)


def fused_cell(proj, c, wts: GateWeights, dt):
    """One LSTM update from :func:`fused_project`'s (z, x) of h and c [N,l_h]: -> (h' dt, c')."""
    h, c, _ = _cell(_gates(*proj, wts), c)
    return h.astype(dt), c


def single_gate_hidden_maps(h0, c0, wts: GateWeights, steps: int, grid: tuple, dt, unroll: int):
    """``steps`` ≥ 1 updates of h0, c0 [N,l_h], forward only, keeping the hidden maps:
    -> (h after the last update [N,l_h], the ``steps − 1`` maps between [steps−1, N, l_h]).

    The maps in between are read from what :func:`_recurrence_fwd` saves for the backward
    pass anyway (h transposed, inside [h^T; 1; x^T]).
    """
    lh = h0.shape[1]
    (h, _), saved = _recurrence_fwd(h0, c0, wts, steps, grid, dt, unroll)
    (*_, augs), (*_, aug_last), _, _ = saved  # augs hold h0..h_{steps-2} transposed
    return h, jnp.swapaxes(jnp.concatenate([augs, aug_last[None]])[1:, :lh], 1, 2)
