"""Reference planners: VIN, GPPN and Hyper-VIN written as plainly as the paper states them.

Every convolution here is ``jax.lax.conv_general_dilated`` (stride 1, zero "same" padding,
float32 accumulation at ``Precision.HIGHEST``), the LSTM cell is the textbook one with four
sigmoid/tanh gates, and every recurrence is one ``lax.scan`` differentiated by JAX. Nothing is
fused, padded or hand-differentiated; use these to check the optimised modules
(:mod:`jgppn.models.gppn`, :mod:`~jgppn.models.vin`, :mod:`~jgppn.models.hypervin`), not to
train fast (``PlannerConfig(impl="reference")`` selects them through ``make_planner``).

Each module declares the same parameters as its optimised counterpart (same names, shapes,
PyTorch-default initialisers, declared through the same :class:`~jgppn.models.common.Conv` and
:class:`~jgppn.models.gppn.LSTMParams` holders), so ``init`` gives the same pytree for the same
key and either module applies the other's parameters. The shared fields (A, O, K, F, l_h,
dtype) are :class:`~jgppn.models.common.PlannerBase`'s, as in the optimised modules. Call
signature and outputs are those of the optimised modules: ``apply({'params': p}, mazes
[B,S,S], goal_maps [B,O,S,S])`` -> float32 logits ``[B,A,O,S,S]``, and with
``return_intermediates=True`` also ``{"h": [K,B,S,S,l_h]}`` (GPPN) or ``{"v": [K,B,O,S,S]}``
(VIN, Hyper-VIN).

Symbols (the paper's): X = concat(maze, goal map) [B,S,S,O+1]; R̄ the reward map [B,S,S,O];
Q̄, V̄ the action-value and value maps; h, c the LSTM hidden and cell maps [B,S,S,l_h]; K the
iteration count; F the recurrent kernel size; l_h hidden channels; l_q q-channels per
orientation; O orientations; A actions. Layouts are NHWC activations and HWIO kernels, q
channel ``o·l_q + j`` (orientation-major) and logit channel ``a·O + o`` (action-major), as in
the optimised modules.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import Conv, PlannerBase, planner_inputs, to_logits, torch_init
from jgppn.models.gppn import LSTMParams
from jgppn.models.highway import Highway, highway_steps

Array = jax.Array


def conv(x: Array, kernel: Array, bias: Array | None = None, dtype=jnp.float32) -> Array:
    """Zero-"same"-padded stride-1 cross-correlation by ``lax.conv_general_dilated``.

    x [B,S,S,Ci] and kernel [F,F,Ci,Co] (HWIO, F odd) are cast to ``dtype``; the sum is
    accumulated in float32 at the highest precision; bias [Co] (float32) is added after.
    Returns float32 [B,S,S,Co].
    """
    y = jax.lax.conv_general_dilated(
        x.astype(dtype), kernel.astype(dtype), window_strides=(1, 1), padding="SAME",
        dimension_numbers=("NHWC", "HWIO", "NHWC"), precision=jax.lax.Precision.HIGHEST,
        preferred_element_type=jnp.float32)
    return y if bias is None else y + bias


def lstm_cell(a: Array, c: Array) -> tuple[Array, Array]:
    """The LSTM cell from its gate pre-activations, PyTorch's gate order (i, f, g, o).

    a [..., 4·l_h] = (a_i, a_f, a_g, a_o), c [..., l_h] the previous cell state:

        i = σ(a_i),  f = σ(a_f),  g = tanh(a_g),  o = σ(a_o)
        c' = f ⊙ c + i ⊙ g,       h' = o ⊙ tanh(c')

    -> (h', c'), float32.
    """
    a_i, a_f, a_g, a_o = jnp.split(a.astype(jnp.float32), 4, axis=-1)
    i, f, g, o = jax.nn.sigmoid(a_i), jax.nn.sigmoid(a_f), jnp.tanh(a_g), jax.nn.sigmoid(a_o)
    c = f * c + i * g
    return o * jnp.tanh(c), c


def value_max(q: Array, num_orientations: int) -> Array:
    """V̄_o = max_ā Q̄_{o,ā}: the max over each orientation's l_q channels,
    [B,S,S,O·l_q] -> [B,S,S,O].

    Read at the first maximal channel, so the gradient goes to that one channel (as PyTorch's
    max). Not ``jnp.max``: its gradient divides by the number of channels equal to the max,
    which is 0/0 where XLA computes the compared q twice with different rounding (seen at
    ``xla_backend_optimization_level`` 0 in Hyper-VIN's backward scan).
    """
    b, s1, s2, _ = q.shape
    q = q.reshape(b, s1, s2, num_orientations, -1)
    best = jnp.argmax(q, axis=-1)[..., None]
    return jnp.take_along_axis(q, best, axis=-1)[..., 0]


def _policy(module: nn.Module, y: Array, in_features: int) -> Array:
    """Logits [B,A,O,S,S] = the 1×1 ``policy`` conv (no bias) of y [B,S,S,in_features]."""
    a, o = module.num_actions, module.num_orientations
    k_pi, _ = Conv(a * o, 1, in_features, use_bias=False, name="policy").weights()
    return to_logits(conv(y, k_pi, dtype=module.dtype), a, o)


def _with_highway(module: nn.Module, update, features, carry, in_features: int,
                  highway: Highway):
    """(logits, highway sum) of a recurrence ``carry = update(carry)`` from layer 1's carry:
    K−1 updates, the highway sum (:mod:`jgppn.models.highway`) in the scan's carry, and the
    1×1 ``policy`` conv of ``features(carry)`` [B,S,S,in_features] as every layer's readout."""
    a, o = module.num_actions, module.num_orientations
    k_pi, _ = Conv(a * o, 1, in_features, use_bias=False, name="policy").weights()

    def logits_of(c):
        return to_logits(conv(features(c), k_pi, dtype=module.dtype), a, o)

    carry, term = highway_steps(update, logits_of, carry, module.k - 1, 1, highway)
    return logits_of(carry), term


def reward_map(mazes, goal_maps, o: int, l_h: int, dt) -> tuple[Array, Array]:
    """VIN's, Hyper-VIN's and DT-VIN's stem, inside the calling module: the input X [B,S,S,O+1] and
    the reward map R̄ = Conv1×1(Conv3×3(X)) [B,S,S,O] (parameters ``h``, ``r``)."""
    x_in = planner_inputs(mazes, goal_maps, o, jnp.float32)
    stem = conv(x_in, *Conv(l_h, 3, o + 1, name="h").weights(), dtype=dt)
    k_r, _ = Conv(o, 1, l_h, use_bias=False, name="r").weights()
    return x_in, conv(stem, k_r, dtype=dt)


class ReferenceGPPN(PlannerBase):
    """GPPN (paper eq. 3), plainly: the parameters of :class:`jgppn.models.gppn.GPPN`.

    Stem: hid = Conv3×3(X) + b, h¹ = Conv3×3(hid) + b (``h0``), c¹ = Conv3×3(hid) + b
    (``c0``). Then for k = 2..K, at every cell (i', j'):

        h^(k)_{i',j'}, c^(k)_{i',j'} = LSTM(a^(k)_{i',j'}, c^(k−1)_{i',j'})

    with the gate pre-activations a [.., 4·l_h] from the F×F neighbourhood of h^(k−1):

    - gate "single" (the paper's experiments): a one-channel input
      x = ConvF×F(h^(k−1) → 1) + b_x, fed to a per-cell LSTMCell(1, l_h):
      a = x·W_ih + b_ih + h^(k−1)_{i',j'}·W_hh + b_hh;
    - gate "full" (a ConvLSTM): a = ConvF×F(h^(k−1) → 4·l_h) + b.

    Logits = Conv1×1(h^(K)) (no bias). ``dtype`` is the operand dtype of every conv and dot
    (accumulation, gates and c stay float32).
    """

    gate: str = "single"

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
        o, lh, f, dt = self.num_orientations, self.l_h, self.f, self.dtype
        x_in = planner_inputs(mazes, goal_maps, o, jnp.float32)  # X [B,S,S,O+1]
        hid = conv(x_in, *Conv(lh, 3, o + 1, name="hid").weights(), dtype=dt)
        h = conv(hid, *Conv(lh, 3, lh, name="h0").weights(), dtype=dt)  # h¹ [B,S,S,l_h]
        c = conv(hid, *Conv(lh, 3, lh, name="c0").weights(), dtype=dt)  # c¹ [B,S,S,l_h]

        if self.gate == "single":
            k_x, b_x = Conv(1, f, lh, name="conv_x").weights()  # [F,F,l_h,1], [1]
            w_ih, w_hh, b_ih, b_hh = LSTMParams(1, lh, name="lstm")()  # [1|l_h, 4·l_h]

            def gate_inputs(h):
                x = conv(h, k_x, b_x, dtype=dt)  # [B,S,S,1]: the one-channel LSTM input
                x_part = jnp.dot(x.astype(dt), w_ih.astype(dt),
                                 preferred_element_type=jnp.float32)
                h_part = jnp.dot(h.astype(dt), w_hh.astype(dt),
                                 preferred_element_type=jnp.float32,
                                 precision=jax.lax.Precision.HIGHEST)
                return x_part + b_ih + h_part + b_hh
        elif self.gate == "full":
            k_g, b_g = Conv(4 * lh, f, lh, name="gates").weights()  # [F,F,l_h,4·l_h], [4·l_h]

            def gate_inputs(h):
                return conv(h, k_g, b_g, dtype=dt)
        else:
            raise ValueError(f"unknown gate {self.gate!r}; expected 'single' or 'full'")

        def step(carry, _):
            h, c = carry
            h, c = lstm_cell(gate_inputs(h), c)
            return (h, c), h

        if highway is not None:
            return _with_highway(self, lambda hc: step(hc, None)[0], lambda hc: hc[0], (h, c),
                                 lh, highway)
        hs = [h]
        if self.k > 1:
            (h, c), later = jax.lax.scan(step, (h, c), None, length=self.k - 1)  # h², .., h^K
            hs.append(later)
        logits = _policy(self, h, lh)
        if not return_intermediates:
            return logits
        return logits, {"h": jnp.concatenate([hs[0][None], *hs[1:]], axis=0)}


class ReferenceVIN(PlannerBase):
    """VIN (paper eq. 1), plainly, as the authors' code: the parameters of
    :class:`jgppn.models.vin.VIN`.

    Stem: R̄ = Conv1×1(Conv3×3(X) + b) (layers ``h``, ``r``; no nonlinearity between). Then

        Q̄^(1) = W^R ⋆ R̄,   V̄^(1) = max_ā Q̄^(1)
        Q̄^(k) = [W^R, W^V] ⋆ [R̄, V̄^(k−1)],   V̄^(k) = max_ā Q̄^(k)   (k = 2..K)
        Q̄ = [W^R, W^V] ⋆ [R̄, V̄^(K)]

    with ⋆ an F×F "same" convolution of the channel-concatenated maps (W^R = ``q``, W^V = ``w``,
    both [F,F,O,l_q·O]). Logits = Conv1×1(Q̄) (no bias): K value maps, K+1 q-convolutions.
    """

    f: int = 5
    l_q: int = 600

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
        o, f, dt = self.num_orientations, self.f, self.dtype
        cq = self.l_q * o
        x_in, r = reward_map(mazes, goal_maps, o, self.l_h, dt)
        w_r = self.param("q", torch_init(o * f * f), (f, f, o, cq))  # W^R
        w_v = self.param("w", nn.initializers.zeros_init(), (f, f, o, cq))  # W^V
        w_rv = jnp.concatenate([w_r, w_v], axis=2)  # [F,F,2O,l_q·O]

        def q_of(v):  # Q̄ = [W^R, W^V] ⋆ [R̄, V̄]
            return conv(jnp.concatenate([r, v], axis=-1), w_rv, dtype=dt)

        def step(v, _):
            v = value_max(q_of(v), o)
            return v, v

        v = value_max(conv(r, w_r, dtype=dt), o)  # V̄^(1)
        if highway is not None:
            return _with_highway(self, lambda v: value_max(q_of(v), o), q_of, v, cq, highway)
        vs = [v]
        if self.k > 1:
            v, later = jax.lax.scan(step, v, None, length=self.k - 1)  # V̄^(2), .., V̄^(K)
            vs.append(later)
        logits = _policy(self, q_of(v), cq)
        if not return_intermediates:
            return logits
        vs = jnp.concatenate([vs[0][None], *vs[1:]], axis=0)  # [K,B,S,S,O]
        return logits, {"v": jnp.transpose(vs, (0, 1, 4, 2, 3))}


def local_conv(x: Array, kernels: Array, dtype=jnp.float32) -> Array:
    """An untied ("locally connected") F×F "same" correlation: a kernel per cell.

    x [B,S,S,C], kernels [B,S,S,F,F,C,Co] -> float32 [B,S,S,Co] with

        out[b,i,j,:] = Σ_{u,v,c} x[b, i+u−F//2, j+v−F//2, c] · kernels[b,i,j,u,v,c,:]

    (x zero off the grid); operands cast to ``dtype``, products summed in float32.
    """
    f = kernels.shape[3]
    p, s1, s2 = f // 2, x.shape[1], x.shape[2]
    xp = jnp.pad(x.astype(dtype), ((0, 0), (p, p), (p, p), (0, 0)))
    kernels = kernels.astype(dtype)
    out = 0.0
    for u in range(f):
        for v in range(f):
            out = out + jnp.einsum("bijc,bijco->bijo", xp[:, u:u + s1, v:v + s2],
                                   kernels[:, :, :, u, v], preferred_element_type=jnp.float32,
                                   precision=jax.lax.Precision.HIGHEST)
    return out


class ReferenceHyperVIN(PlannerBase):
    """Hyper-VIN (paper appendix), plainly: the parameters of
    :class:`jgppn.models.hypervin.HyperVIN`.

    Stem R̄ as in :class:`ReferenceVIN`. A hypernetwork predicts a kernel per cell (i', j'):
    W = Conv1×1(ReLU(ConvH×H(X) + b)) + b (layers ``hyper_hidden``, ``hyper_out``; H =
    ``hyper_kernel``, 3 by default), read as
    [B,S,S, 2, F,F,O, l_q·O]: W_R (index 0) and W_V (index 1). Then

        V̄^(1) = max_ā (W_R ⊛ R̄),   V̄^(k) = max_ā (W_R ⊛ R̄ + W_V ⊛ V̄^(k−1))   (k = 2..K)

    with ⊛ the untied F×F correlation :func:`local_conv`; logits = Conv1×1(W_R ⊛ R̄ +
    W_V ⊛ V̄^(K)) (no bias).
    """

    f: int = 3
    l_q: int = 32
    hyper_kernel: int = 3

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
        o, f, dt = self.num_orientations, self.f, self.dtype
        cq = self.l_q * o
        x_in, r = reward_map(mazes, goal_maps, o, self.l_h, dt)

        hidden = conv(x_in, *Conv(self.l_h, self.hyper_kernel, o + 1,
                                  name="hyper_hidden").weights(), dtype=dt)
        k_w, b_w = Conv(2 * f * f * o * cq, 1, self.l_h, name="hyper_out").weights()
        w = conv(jax.nn.relu(hidden), k_w, b_w, dtype=dt)
        w = w.reshape(*w.shape[:3], 2, f, f, o, cq)
        w_r, w_v = w[:, :, :, 0], w[:, :, :, 1]  # [B,S,S,F,F,O,l_q·O] each

        q_r = local_conv(r, w_r, dt)  # W_R ⊛ R̄, fixed over the iterations

        def q_of(v):
            return q_r + local_conv(v, w_v, dt)

        def step(v, _):
            v = value_max(q_of(v), o)
            return v, v

        v = value_max(q_r, o)  # V̄^(1)
        if highway is not None:
            return _with_highway(self, lambda v: value_max(q_of(v), o), q_of, v, cq, highway)
        vs = [v]
        if self.k > 1:
            v, later = jax.lax.scan(step, v, None, length=self.k - 1)
            vs.append(later)
        logits = _policy(self, q_of(v), cq)
        if not return_intermediates:
            return logits
        vs = jnp.concatenate([vs[0][None], *vs[1:]], axis=0)
        return logits, {"v": jnp.transpose(vs, (0, 1, 4, 2, 3))}
