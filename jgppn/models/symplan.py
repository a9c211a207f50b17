"""GPPN's successors from SymPlan (Zhao et al., ICLR 2023): ConvGPPN, SymVIN and SymGPPN.

Symbols: X = concat(maze, goal map) [B,S,S,O+1]; R the reward field; Q, V the action-value
and value fields; h, c the ConvLSTM's hidden and cell fields; K iterations; F the recurrent
kernel size; l_h stem features; l_q recurrent features (fields); |G| the group order
(:mod:`jgppn.models.groups`; 1 for ConvGPPN). A regular field of l features has l·|G|
channels, field-major. Every convolution is zero-"same"-padded, stride 1.

**SymVIN** (VIN with group convolutions):

    H = Conv3×3_inv(X) + b              (an invariant filter: trivial features, l_h of them)
    R(x, h) = Σ_c w_c H(x, c)           (1×1 trivial → one regular field, constant in h)
    V⁰ = 0;  Q^k = GConvF×F([R ⊕ V^(k−1)]),  V^k(x, h) = max_c Q^k(x, c, h)   (k = 1..K)
    logits = Conv1×1(GConvF×F([R ⊕ V^K]))

K value fields from K+1 q-convolutions, as :class:`~jgppn.models.vin.VIN` (V¹ = max of the
q-conv of [R ⊕ 0], i.e. of R alone). The q-conv has no bias.

**SymGPPN** (a ConvLSTM of group convolutions, the reward fed at every step):

    H = Lift3×3(X) + b (l_h regular fields),  R = GConv1×1(H) (one regular field per O)
    h⁰ = c⁰ = GConvF×F(R)  (l_q regular fields)
    a = GConvF×F([R ⊕ h^(k−1)]) → (i, f, g, o), each l_q regular fields     (k = 1..K)
    c^k = σ(f) ⊙ c^(k−1) + σ(i) ⊙ tanh(g),   h^k = σ(o) ⊙ tanh(c^k)
    logits = Conv1×1(h^K)

No bias in the recurrence (the SymPlan code declares the LSTM biases but never adds them).

**ConvGPPN** is SymGPPN over the trivial group: plain convolutions, any mechanism (O
orientations: R has O channels, the logits A·O). It differs from both of GPPN's gate variants
(:class:`~jgppn.models.gppn.GPPN`): GPPN sees the maze only through its initial state h¹, c¹
(from a conv stem of width l_h) and its recurrence reads only h — the "single" gate through a
one-channel F×F conv feeding a per-cell LSTMCell, the "full" gate through an F×F conv of h to
all four gates — while ConvGPPN's state is l_q channels wide, starts from a conv of the reward
map, and every step's gates are an F×F conv of the reward map *and* h, so the goal and walls
re-enter at every iteration (as VIN's R does); it has no gate biases.

**Readout.** ``equivariant_head=False`` (SymPlan's default): a plain 1×1 conv of the final field
to the A·O logits, which is not equivariant. ``True`` (SymVIN, SymGPPN; NEWS and Moore): a 1×1
group convolution to one regular field per action orbit, pooled onto the actions
(:func:`~jgppn.models.groups.action_pooling`), so that the logits of a transformed maze are
the transformed logits with the action channels permuted.

The plain versions (a Python loop over the K steps, group convolutions by transforming the
input instead of the filter) are :mod:`jgppn.models.reference_symplan`.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import (
    OptimisedPlannerBase,
    conv2d,
    conv2d_lax,
    dense,
    planner_inputs,
    to_logits,
    torch_init,
)
from jgppn.models.config import module_impl
from jgppn.models.gppn import lstm_update
from jgppn.models.groups import (
    action_pooling,
    field_max,
    get_group,
    group_bank,
    invariant_kernel,
    lift_bank,
    regular_bias,
)
from jgppn.models.remat import checkpointed_steps, segment_length
from jgppn.worlds.mechanisms import get_mechanism

Array = jax.Array

__all__ = ["ConvGPPN", "SymGPPN", "SymVIN", "symvin_params", "gated_params", "head_params"]


def _param(module: nn.Module, name: str, shape: tuple[int, ...], fan_in: int) -> Array:
    return module.param(name, torch_init(fan_in), shape)


def head_params(module: nn.Module, in_fields: int):
    """The readout's parameters, declared on ``module``: the plain 1×1 ``policy`` kernel
    [l·|G|, A·O], or with ``module.equivariant_head`` the group filter ``policy`` [1,1,l,|G|,
    n_orbits] and the (static) pooling [n_orbits·|G|, A]."""
    group = get_group(module.group)
    n, a, o = group.order, module.num_actions, module.num_orientations
    if not module.equivariant_head:
        return _param(module, "policy", (in_fields * n, a * o), in_fields * n), None
    pool = action_pooling(get_mechanism(module.mechanism), group)
    orbits = pool.shape[0] // n
    psi = _param(module, "policy", (1, 1, in_fields, n, orbits), in_fields * n)
    return psi, pool


def symvin_params(module: nn.Module):
    """SymVIN's parameters, declared on ``module``: the stem filter ``h`` [3,3,O+1,l_h] and
    bias [l_h], the reward weights ``r`` [l_h, 1], the q-conv group filter ``q``
    [F,F,2,|G|,l_q]; then :func:`head_params`."""
    group, o, f = get_group(module.group), module.num_orientations, module.f
    n, lh, lq = group.order, module.l_h, module.l_q
    stem = (_param(module, "h_kernel", (3, 3, o + 1, lh), (o + 1) * 9),
            _param(module, "h_bias", (lh,), (o + 1) * 9))
    w_r = _param(module, "r", (lh, o), lh)
    psi_q = _param(module, "q", (f, f, 2 * o, n, lq), 2 * o * n * f * f)
    return stem, w_r, psi_q, head_params(module, lq)


def gated_params(module: nn.Module):
    """ConvGPPN's / SymGPPN's parameters, declared on ``module``: the lifting stem ``h`` [3,3,
    O+1,l_h] and per-field bias [l_h], the reward filter ``r`` [1,1,l_h,|G|,O], the initial
    state filter ``q0`` [F,F,O,|G|,l_q], the gate filter ``gates`` [F,F,O+l_q,|G|,4·l_q]
    (gate blocks i, f, g, o); then :func:`head_params`."""
    group, o, f = get_group(module.group), module.num_orientations, module.f
    n, lh, lq = group.order, module.l_h, module.l_q
    stem = (_param(module, "h_kernel", (3, 3, o + 1, lh), (o + 1) * 9),
            _param(module, "h_bias", (lh,), (o + 1) * 9))
    psi_r = _param(module, "r", (1, 1, lh, n, o), lh * n)
    psi_q0 = _param(module, "q0", (f, f, o, n, lq), o * n * f * f)
    psi_g = _param(module, "gates", (f, f, o + lq, n, 4 * lq), (o + lq) * n * f * f)
    return stem, psi_r, psi_q0, psi_g, head_params(module, lq)


class _SymPlanBase(OptimisedPlannerBase):
    """Fields shared by the three planners (after :class:`OptimisedPlannerBase`'s)."""

    l_q: int = 40
    group: str = "d4"
    equivariant_head: bool = False
    mechanism: str = "news"
    impl: str = "auto"

    def _conv(self):
        """The F×F convolution of the recurrence: patch matmuls ("custom", "autodiff") or
        ``lax.conv`` ("conv")."""
        return conv2d_lax if module_impl(self.impl) == "conv" else conv2d

    def _readout(self, y: Array, head) -> Array:
        """Logits [B,A,O,S,S] of the final field y [B,S,S,l·|G|]."""
        kernel, pool = head
        dt = self.dtype
        if pool is not None:
            kernel = group_bank(kernel, get_group(self.group))[0, 0] @ jnp.asarray(pool)
        return to_logits(dense(y.astype(dt), kernel.astype(dt)), self.num_actions,
                         self.num_orientations)

    def _steps(self, step, carry):
        """K applications of ``step`` (carry -> carry) by ``lax.scan``, checkpointed per
        ``remat``."""
        def run(c, n):
            return jax.lax.scan(lambda c, _: (step(c), None), c, None, length=n,
                                unroll=self.unroll)[0]

        return checkpointed_steps(run, carry, self.k, segment_length(self.remat, self.k))


class SymVIN(_SymPlanBase):
    """SymVIN (module docstring): ``apply({'params': p}, mazes [B,S,S], goal_maps [B,1,S,S])``
    -> logits [B,A,1,S,S]; with ``return_intermediates=True`` also ``{"v": [K,B,S,S,|G|],
    "q": [B,S,S,l_q·|G|]}`` (the value fields and the readout's input)."""

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False):
        group, o, dt = get_group(self.group), self.num_orientations, self.dtype
        (k_h, b_h), w_r, psi_q, head = symvin_params(self)
        x = planner_inputs(mazes, goal_maps, o, dt)
        stem = conv2d(x, invariant_kernel(k_h, group).astype(dt)) + b_h
        r = _constant_regular(dense(stem.astype(dt), w_r.astype(dt)), group)  # [B,S,S,O·|G|]
        bank = group_bank(psi_q, group).astype(dt)
        conv = self._conv()

        def q_of(v):
            return conv(jnp.concatenate([r, v], axis=-1).astype(dt), bank)

        def step(v):
            return field_max(q_of(v), group)

        v0 = jnp.zeros_like(r)
        if return_intermediates:
            v, vs = jax.lax.scan(lambda v, _: (step(v),) * 2, v0, None, length=self.k)
            q = q_of(v)
            return self._readout(q, head), {"v": vs.astype(jnp.float32),
                                            "q": q.astype(jnp.float32)}
        v = self._steps(step, v0)
        return self._readout(q_of(v), head)


def _constant_regular(scalars: Array, group) -> Array:
    """Trivial features [..., C] as regular fields constant along the group axis
    [..., C·|G|] (a 1×1 trivial → regular layer's output)."""
    return jnp.repeat(scalars, group.order, axis=-1)


class SymGPPN(_SymPlanBase):
    """SymGPPN (module docstring): ``apply({'params': p}, mazes [B,S,S], goal_maps [B,O,S,S])``
    -> logits [B,A,O,S,S]; with ``return_intermediates=True`` also ``{"h": [K,B,S,S,
    l_q·|G|]}`` (h¹..h^K, the last one the readout's input)."""

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False):
        group, o, dt = get_group(self.group), self.num_orientations, self.dtype
        (k_h, b_h), psi_r, psi_q0, psi_g, head = gated_params(self)
        x = planner_inputs(mazes, goal_maps, o, dt)
        stem = conv2d(x, lift_bank(k_h, group).astype(dt)) + regular_bias(b_h, group)
        r = dense(stem.astype(dt), group_bank(psi_r, group)[0, 0].astype(dt))  # [B,S,S,O·|G|]
        conv = self._conv()
        h0 = conv(r.astype(dt), group_bank(psi_q0, group).astype(dt))
        gates = group_bank(psi_g, group).astype(dt)

        def step(hc):
            h, c = hc
            a = conv(jnp.concatenate([r, h], axis=-1).astype(dt), gates)
            # field-major channels: the gate blocks i, f, g, o are contiguous l_q·|G| slices
            h, c = lstm_update(a, c, jnp.float32)
            return h, c

        if return_intermediates:
            def keep(hc, _):
                hc = step(hc)
                return hc, hc[0]

            (h, _), hs = jax.lax.scan(keep, (h0, h0), None, length=self.k)
            return self._readout(h, head), {"h": hs.astype(jnp.float32)}
        h, _ = self._steps(step, (h0, h0))
        return self._readout(h, head)


class ConvGPPN(SymGPPN):
    """ConvGPPN: :class:`SymGPPN` over the trivial group (``make_planner`` builds it with
    ``group="trivial"`` whatever ``PlannerConfig.group`` says; see the module
    docstring for how it differs from GPPN's "single" and "full" gates). Any mechanism:
    ``goal_maps [B,O,S,S]`` -> logits [B,A,O,S,S]."""

    group: str = "trivial"


def model_class(name: str):
    """The module of ``PlannerConfig.model`` "convgppn", "symvin" or "symgppn"."""
    return {"convgppn": ConvGPPN, "symvin": SymVIN, "symgppn": SymGPPN}[name]

