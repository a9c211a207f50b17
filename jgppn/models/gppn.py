"""Gated Path Planning Network (Lee, Parisotto et al. 2018), as in the authors' code.

Symbols (the paper's): X = concat(maze, goal map) [B,S,S,O+1]; h, c the LSTM hidden and cell
maps [B,S,S,l_h]; K the iteration count; F the recurrent kernel size; l_h hidden channels;
O orientations, A actions. The planner is

    hid = Conv3×3(X) + b,   h¹ = Conv3×3(hid) + b (``h0``),   c¹ = Conv3×3(hid) + b (``c0``)
    for k = 2..K, at every cell:  h^(k), c^(k) = LSTM(a^(k), c^(k−1))
    logits = Conv1×1(h^(K)) (``policy``, no bias)

with the LSTM's gate pre-activations a [.., 4·l_h] from the F×F neighbourhood of h^(k−1):

- gate "single" (the paper's experiments and the authors' code): the maze enters only through
  h¹/c¹; a one-channel input x = ConvF×F(h^(k−1) → 1) + b_x (``conv_x``) feeds a PyTorch-style
  LSTMCell(1, l_h) (``lstm``) applied at every cell independently:
  a = x·W_ih + b_ih + h^(k−1)·W_hh + b_hh;
- gate "full": a ConvLSTM, a = ConvF×F(h^(k−1) → 4·l_h) + b (``gates``), i.e. full input gating.

K hidden maps h¹..h^K: h¹ from the stem and K−1 LSTM updates, as in the original. The LSTM
gate order along the 4·l_h axis is PyTorch's (i, f, g, o); both PyTorch bias vectors
(``b_ih``, ``b_hh``) are kept so parameter counts match. Weights are stored input-major
(``w_ih [1, 4·l_h]``, ``w_hh [l_h, 4·l_h]``), the transpose of PyTorch's layout. Logit channel
``a·O + o`` (action-major) is reshaped to ``[B, A, O, S, S]``.

The fast single-gate recurrence (one fused matmul, padding, tanh-form gates, a hand-written
backward pass) is :mod:`jgppn.models.gppn_fused`; this module is the model and its readable
``impl="conv"`` form.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import (
    Conv,
    OptimisedPlannerBase,
    conv2d,
    conv2d_lax,
    conv2d_pair,
    dense,
    planner_inputs,
    to_logits,
    uniform_init,
)
from jgppn.models.config import module_impl
from jgppn.models.gppn_fused import (
    GateWeights,
    fused_cell,
    fused_project,
    gate_weights,
    single_gate_hidden_maps,
    single_gate_recurrence,
)
from jgppn.models.highway import Highway, highway_steps
from jgppn.models.remat import checkpointed_steps, segment_length

__all__ = ["GPPN", "GateWeights", "LSTMParams", "lstm_update", "single_gate_recurrence"]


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


class GPPN(OptimisedPlannerBase):
    """GPPN planner: ``apply({'params': p}, mazes [B,S,S], goal_maps [B,O,S,S])`` -> [B,A,O,S,S].

    With ``return_intermediates=True`` also returns ``{"h": [K,B,S,S,l_h]}`` (float32, h0 first).

    ``impl`` picks how the recurrence is computed (same maths, speed only; see
    ``PlannerConfig.impl``): "auto" (default) is "custom" on CPU and "conv" elsewhere
    (:func:`~jgppn.models.config.resolve_impl`, at trace time). Single gate: "custom": the
    one-channel F×F conv shares a matmul with ``h·w_hh`` (per-tap projections, then a shifted
    sum) and the backward pass is hand-written (:mod:`jgppn.models.gppn_fused`); "autodiff":
    the same forward, differentiated by JAX; "conv": the readable form, x by
    ``lax.conv_general_dilated`` (:func:`~jgppn.models.common.conv2d_lax`) plus a separate
    ``h·w_hh`` dot, differentiated by JAX. Full gate (always differentiated by JAX): the F×F
    gate conv as a patch matmul (:func:`~jgppn.models.common.conv2d`, im2col) for "custom"
    and "autodiff", by ``lax.conv_general_dilated`` for "conv". Only the recurrence differs:
    in every form the stem is one composed conv pair of patch matmuls
    (:func:`~jgppn.models.common.conv2d_pair`) and the 1×1 policy a dense. "reference" is
    :class:`jgppn.models.reference.ReferenceGPPN` (``lax.conv`` everywhere), which
    ``make_planner`` builds.

    ``remat`` (memory only, see :mod:`jgppn.models.remat`): 0 off; n ≥ 1 runs the K−1 updates
    as segments of n (the last one shorter when n does not divide K−1), each under
    ``jax.checkpoint``, so the backward pass keeps only (h, c) at each segment's start; -1
    uses n = round(√K). With every ``impl`` and both gates a segment is a call of the same
    recurrence on fewer steps: for "custom" each segment is one :func:`single_gate_recurrence`,
    whose hand-written backward pass then runs per segment on residuals that its forward
    recomputes just before; for "autodiff"/"conv" and the full gate JAX differentiates each
    segment's scan. ``return_intermediates`` (no gradients taken) ignores ``remat``.

    ``highway=Highway(actions, lengths, J)`` (:mod:`jgppn.models.highway`) returns
    ``(logits, H)``: the same logits and the highway sum H (float32 []) of layers J, 2J, .. ≤ K,
    layer n the policy of h^n, summed inside the scan. That path is differentiated by JAX in
    every form (the single gate's "custom" runs its forward as "autodiff") and checkpointed
    per ``remat`` like the others.
    """

    gate: str = "single"
    impl: str = "auto"

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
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

        pi = Conv(self.num_actions * o, 1, lh, use_bias=False, dtype=dt, name="policy")
        readout = None
        if highway is not None:
            if return_intermediates:
                raise ValueError("return_intermediates and highway cannot be combined")
            k_pi = pi.weights()[0][0, 0].astype(dt)

            def logits_of(hc):
                h = hc[0].reshape(*grid, lh).astype(dt)
                return to_logits(dense(h, k_pi), self.num_actions, o)

            readout = (highway, logits_of)
        if self.gate == "single":
            h, mid = self._single_gate(h0, c0, grid, return_intermediates, readout)
        else:
            h, mid = self._full_gate(h0, c0, grid, return_intermediates, readout)
        logits = to_logits(pi(h.reshape(*grid, lh)), self.num_actions, o)
        if highway is not None:
            return logits, mid
        if not return_intermediates:
            return logits
        hs = [h0[None]] + ([mid, h[None]] if self.k > 1 else [])
        hs = jnp.concatenate(hs, axis=0).reshape(-1, *grid, lh)
        return logits, {"h": hs.astype(jnp.float32)}

    def _single_gate(self, h0, c0, grid, keep, readout=None):
        """K−1 single-gate updates of h0, c0 [N,l_h]: -> (h, h1..h_{K-2} [K−2,N,l_h] | None);
        with ``readout`` = (highway, logits_of): -> (h, highway sum)."""
        f, lh, dt, steps = self.f, self.l_h, self.dtype, self.k - 1
        k_x, b_x = Conv(1, f, lh, name="conv_x").weights()
        w_ih, w_hh, b_ih, b_hh = LSTMParams(1, lh, name="lstm")()
        impl = module_impl(self.impl)
        if steps == 0 and readout is None:
            return h0, None
        if impl == "conv":
            w_hh, k_x = w_hh.astype(dt), k_x.astype(dt)

            def project(h):
                x = conv2d_lax(h.reshape(*grid, lh), k_x).reshape(-1, 1) + b_x
                return dense(h, w_hh), x

            def cell(proj, c):
                return lstm_update(proj[0] + proj[1] * w_ih[0] + b_ih + b_hh, c, dt)

            if readout is not None:
                return self._highway(project, cell, h0, c0, steps, readout)
            return self._recurrence(project, cell, h0, c0, steps, keep)

        # "custom" and "autodiff": the fused recurrence of jgppn.models.gppn_fused.
        wts = gate_weights(k_x, b_x, w_ih, w_hh, b_ih, b_hh, dt)
        if readout is not None:
            return self._highway(lambda h: fused_project(h, wts, grid),
                                 lambda proj, c: fused_cell(proj, c, wts, dt),
                                 h0, c0, steps, readout)
        if keep:  # the forward pass alone, keeping the hidden maps
            return single_gate_hidden_maps(h0, c0, wts, steps, grid, dt, self.unroll)
        if impl == "custom":
            def run(hc, n):
                return single_gate_recurrence(*hc, wts, n, grid, dt, self.unroll)

            segment = segment_length(self.remat, self.k)
            return checkpointed_steps(run, (h0, c0), steps, segment)[0], None

        return self._recurrence(lambda h: fused_project(h, wts, grid),
                                lambda proj, c: fused_cell(proj, c, wts, dt),
                                h0, c0, steps, keep)

    def _full_gate(self, h0, c0, grid, keep, readout=None):
        """K−1 ConvLSTM updates (all 4 gates from ConvF×F(h)); same outputs as _single_gate."""
        lh, dt = self.l_h, self.dtype
        k_g, b_g = Conv(4 * lh, self.f, lh, name="gates").weights()
        k_g = k_g.astype(dt)
        conv = conv2d_lax if module_impl(self.impl) == "conv" else conv2d
        if self.k == 1 and readout is None:
            return h0, None

        def project(h):
            return conv(h.reshape(*grid, lh), k_g).reshape(-1, 4 * lh) + b_g

        def cell(pre, c):
            return lstm_update(pre, c, dt)

        if readout is not None:
            return self._highway(project, cell, h0, c0, self.k - 1, readout)
        return self._recurrence(project, cell, h0, c0, self.k - 1, keep)

    def _highway(self, project, cell, h0, c0, steps, readout):
        """``steps`` updates ``h, c = cell(project(h), c)`` with the highway sum of
        ``readout`` = (highway, logits_of) in the scan carry: -> (h, highway sum)."""
        highway, logits_of = readout
        (h, _), term = highway_steps(lambda hc: cell(project(hc[0]), hc[1]), logits_of,
                                     (h0, c0), steps, 1, highway,
                                     segment_length(self.remat, self.k), self.unroll)
        return h, term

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
    """``steps`` ≥ 1 updates ``h, c = cell(project(h), c)`` as one scan: -> (h, c, stacked
    h1..h_{steps-1} or None). The carry is the projection of h, not h (see
    :func:`jgppn.models.gppn_fused._recurrence_fwd` for why)."""
    def body(carry, _):
        proj, c = carry
        h, c = cell(proj, c)
        return (project(h), c), (h if keep else None)

    (proj, c), mid = jax.lax.scan(body, (project(h0), c0), None, length=steps - 1,
                                  unroll=unroll)
    return (*cell(proj, c), mid)
