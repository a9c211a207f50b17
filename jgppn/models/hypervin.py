"""Hyper-VIN (GPPN paper, appendix): a VIN whose recurrent convolution is untied per cell and
predicted from the maze.

Same stem (h, r), max over q-channels, K and channel orders as :mod:`jgppn.models.vin`. A
hypernetwork on X = concat(maze, goal map) predicts, at every cell (i, j), one kernel
``W[i,j]`` of shape ``[F·F·2O, l_q·O]``:

    hyper = ReLU(ConvH×H(O+1 → l_h, bias)(X));  W = Conv1×1(l_h → F·F·2O·l_q·O, bias)(hyper)

with H = ``hyper_kernel`` (3 by default; 1 gives each cell's kernel only its own maze cell and
goal entry).

Rows ``(u·F+v)·O + c`` (the :func:`extract_patches` order) of the first ``F·F·O`` rows are W_R
(applied to r), the remaining ``F·F·O`` rows W_V (applied to v); columns are q-channels in the
VIN's orientation-major order. Then, with P(·) the F×F patches of a map,

    q_R = P(r)·W_R (fixed), v¹ = max(q_R), v^{k+1} = max(q_R + P(v^k)·W_V), q = q_R + P(v^K)·W_V.

All parameters use PyTorch default init. The per-cell kernels cost S²·F²·2O·l_q·O numbers per
maze, so keep ``l_q`` small (the paper halved the hidden sizes and used F=3 for this model).

``impl`` (same maths, speed only): "custom" (the default on CPU) back-propagates through the
recurrence by hand (:func:`value_recurrence`): each max passes its gradient to one channel,
so a step's adjoint gathers one kernel column per orientation instead of reading, and
adding to, a dense ``[F·F·O, l_q·O]`` kernel gradient at every cell. "autodiff" (and "conv",
the default on accelerators: Hyper-VIN has no convolution to hand to cuDNN) is the same
forward differentiated by JAX; "reference" is
:class:`jgppn.models.reference.ReferenceHyperVIN`. The measurement behind "custom" is in
experiments/bench/PERFORMANCE.md.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import (
    Conv,
    OptimisedPlannerBase,
    dense,
    fold_patches,
    reward_stem,
    to_logits,
)
from jgppn.models.config import module_impl
from jgppn.models.highway import Highway, highway_steps
from jgppn.models.remat import segment_length
from jgppn.models.vin import channel_max
from jgppn.models.vin_sparse import (
    flat_patches,
    sparse_recurrence,
    value_autodiff,
    value_forward,
)


def patch_matmul(patches, kernels):
    """Per-cell matmul: [..., P] x [..., P, C] -> [..., C] (float32).

    Written as a broadcast product and a sum over P (one fused loop); the equivalent batched
    dot (one [1,P]x[P,C] per cell) took twice as long to compile on CPU.
    """
    prod = patches[..., :, None].astype(jnp.float32) * kernels.astype(jnp.float32)
    return prod.sum(axis=-2)


# The recurrence on N = B·S·S rows of ``grid`` = (B, S, S): pr = P(r) [N, F·F·O], per-cell
# kernels w_r, w_v [N, F·F·O, l_q·O]; -> the final q [N, l_q·O] (float32). VIN's forward
# (:func:`~jgppn.models.vin_sparse.value_forward`) with the per-cell product for each q-conv.
_value_fwd = functools.partial(value_forward, apply=patch_matmul)


def _value_vjp_bwd(k, grid, f, o, unroll, saved, dq):
    """Cotangents of (pr, w_r, w_v) from that of the final q [N, l_q·O] and
    :func:`_value_fwd`'s residuals (v¹..v^(K−1), each max's channels, v^K)."""
    pr, w_r, w_v, idx1, vs, idxs, v_last = saved
    n, c = dq.shape
    offsets = jnp.arange(o, dtype=jnp.int32) * (c // o)
    dq = dq.astype(jnp.float32)

    def fold(dp):
        return fold_patches(dp.reshape(*grid, -1), f).reshape(n, o)

    # The final q = q_R + P(v^K)·W_V: a dense cotangent.
    dv = fold(jnp.einsum("npc,nc->np", w_v, dq, preferred_element_type=jnp.float32))

    def body(dv, cols):
        # v^(k+1) = max(q_R + P(v^k)·W_V) sends dv to column cols of q (one per orientation),
        # hence to P(v^k) through those columns of W_V only.
        w_cols = jnp.take_along_axis(w_v, cols[:, None, :], axis=2).astype(jnp.float32)
        return fold(jnp.einsum("npo,no->np", w_cols, dv)), dv

    cols = idxs + offsets  # [K−1, N, O]
    dv1, dvs = jax.lax.scan(body, dv, cols, reverse=True, unroll=unroll)

    # Each max's cotangent of q is dv at its columns: scatter-adds of (K−1)·N·O entries (a
    # dense [K, N, C] stack summed over K instead ran XLA:CPU's slow major-axis reduction;
    # experiments/bench/PERFORMANCE.md).
    rows = jnp.arange(n, dtype=jnp.int32)[:, None]
    dq_r = dq.at[rows, jnp.concatenate([cols, (idx1 + offsets)[None]], axis=0)].add(
        jnp.concatenate([dvs, dv1[None]], axis=0))  # q_R is in every q-map, v¹'s max too
    # dW_V = Σ over the q-maps that read v of P(v)ᵀ·dq: dense for the final q, one column per
    # orientation for each of the K−1 updates.
    p_in = jax.vmap(lambda v: flat_patches(v, grid, f, jnp.float32))(vs)  # [K−1, N, P]
    p_last = flat_patches(v_last, grid, f, jnp.float32)
    taps = jnp.arange(p_last.shape[1], dtype=jnp.int32)
    dw_v = (p_last[:, :, None] * dq[:, None, :]).at[rows[..., None], taps, cols[..., None]].add(
        dvs[..., None] * p_in[:, :, None, :])
    pr32 = pr.astype(jnp.float32)
    dw_r = pr32[:, :, None] * dq_r[:, None, :]
    dpr = jnp.einsum("npc,nc->np", w_r, dq_r, preferred_element_type=jnp.float32)
    return dpr.astype(pr.dtype), dw_r.astype(w_r.dtype), dw_v.astype(w_v.dtype)


value_recurrence = sparse_recurrence(_value_vjp_bwd, patch_matmul, doc="""Final q [N, l_q·O] of
    the Hyper-VIN recurrence (see :func:`_value_fwd`); arguments ``(pr, w_r, w_v, k, grid, f,
    o, unroll)``.

    The backward pass uses that each max passes its gradient to one channel (the first
    maximal one, as PyTorch's max does): a step's cotangent of q is one entry per orientation,
    so the step's adjoint gathers those kernel columns, and the kernel gradients get those
    columns by scatter-adds after the loop; only the final q's cotangent is dense.
    """)


class HyperVIN(OptimisedPlannerBase):
    """Hyper-VIN planner; same call signature and outputs as :class:`~jgppn.models.vin.VIN`.

    ``impl``: "custom", "autodiff" or "conv" (the last two the same code here), "auto" per
    backend (see the module docstring and ``PlannerConfig.impl``).
    ``remat`` (memory only, see :mod:`jgppn.models.remat`): 0 off; n ≥ 1 runs the K−1 value
    updates as segments of n (the last one shorter when n does not divide K−1), each under
    ``jax.checkpoint`` (JAX differentiates each segment's scan); -1 uses n = round(√K).
    "custom" with remat runs that checkpointed "autodiff" form (its own backward pass keeps
    v^k and the max's channel for all K steps). ``return_intermediates`` (no gradients taken)
    ignores it.
    ``highway=Highway(actions, lengths, J)`` returns ``(logits, H)`` as
    :class:`~jgppn.models.vin.VIN`'s (differentiated by JAX in every form).
    """

    f: int = 3
    l_q: int = 32
    impl: str = "auto"
    hyper_kernel: int = 3

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
        o, f, dt = self.num_orientations, self.f, self.dtype
        cq, taps = self.l_q * o, f * f * o
        x, r = reward_stem(mazes, goal_maps, o, self.l_h, dt)
        grid = x.shape[:3]

        hyper = nn.relu(Conv(self.l_h, self.hyper_kernel, o + 1, dtype=dt,
                             name="hyper_hidden")(x))
        w = Conv(2 * taps * cq, 1, self.l_h, dtype=dt, name="hyper_out")(hyper)
        w = w.reshape(-1, 2 * taps, cq).astype(dt)
        w_r, w_v = w[:, :taps, :], w[:, taps:, :]

        pr = flat_patches(r.reshape(-1, o), grid, f, dt)
        args = (pr, w_r, w_v, self.k, grid, f, o, self.unroll)
        vs = None
        pi = Conv(self.num_actions * o, 1, cq, use_bias=False, dtype=dt, name="policy")
        if highway is not None:
            if return_intermediates:
                raise ValueError("return_intermediates and highway cannot be combined")
            q_r = patch_matmul(pr, w_r)
            k_pi = pi.weights()[0][0, 0].astype(dt)

            def qmap(v):
                return q_r + patch_matmul(flat_patches(v, grid, f, dt), w_v)

            def logits_of(v):
                y = dense(qmap(v).reshape(*grid, cq).astype(dt), k_pi)
                return to_logits(y, self.num_actions, o)

            v, term = highway_steps(lambda v: channel_max(qmap(v), o), logits_of,
                                    channel_max(q_r, o), self.k - 1, 1, highway,
                                    segment_length(self.remat, self.k), self.unroll)
            return to_logits(pi(qmap(v).reshape(*grid, cq)), self.num_actions, o), term
        if return_intermediates:
            q, _, vs = _value_fwd(*args)
            vs = vs.reshape(self.k, *grid, o)
        elif module_impl(self.impl) == "custom" and not self.remat:
            q = value_recurrence(*args)
        else:  # "autodiff" or "conv"
            q = value_autodiff(*args, segment_length(self.remat, self.k), apply=patch_matmul)
        logits = to_logits(pi(q.reshape(*grid, cq)), self.num_actions, o)
        if not return_intermediates:
            return logits
        return logits, {"v": jnp.transpose(vs, (0, 1, 4, 2, 3)).astype(jnp.float32)}
