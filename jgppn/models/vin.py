"""Value Iteration Network (Tamar et al. 2016), as in the GPPN authors' implementation.

Channel orders (NHWC inside, documented so weights and maps can be read):

- q has ``l_q·O`` channels, **orientation-major**: channel ``o·l_q + j`` is q-channel j of
  orientation o (PyTorch's ``q.view(B, O, l_q, S, S)``). ``v[..., o] = max_j q[..., o·l_q + j]``.
- The recurrent kernels ``q`` (Wq, applied to r) and ``w`` (applied to v) are HWIO
  ``[F, F, O, l_q·O]``; the original's ``conv(concat(r, v), concat(Wq, w))`` is computed as
  ``conv(r, Wq) + conv(v, w)``, with ``conv(r, Wq)`` hoisted out of the loop since r is fixed.
- Logit channel ``a·O + o`` (action-major) is reshaped to ``[B, A, O, S, S]``.

K: v¹ = max(conv(r, Wq)), then K−1 updates v^{k+1} = max(conv(r, Wq) + conv(v^k, w)), then one
final q = conv(r, Wq) + conv(v^K, w) feeds the 1×1 policy conv: K value maps, K+1 q-convs.
Here r = Conv1×1(Conv3×3(X)) is the paper's reward map R̄ (layers ``h``, ``r``), q and v its
Q̄ and V̄, Wq and w its W^R and W^V, F the kernel size, l_h the stem's hidden channels.

Below are the model and its readable ``impl="conv"`` recurrence; :mod:`jgppn.models.vin_sparse`
holds the fast one (patch matmuls, a sparse hand-written backward pass through the max).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import (
    Conv,
    OptimisedPlannerBase,
    conv2d_lax,
    dense,
    reward_stem,
    to_logits,
    torch_init,
)
from jgppn.models.config import module_impl
from jgppn.models.highway import Highway, highway_steps
from jgppn.models.remat import checkpointed_steps, segment_length
from jgppn.models.vin_sparse import (
    flat_patches,
    value_autodiff,
    value_maps,
    value_recurrence,
    value_segmented,
)

__all__ = ["VIN", "channel_max", "value_recurrence"]


def channel_max(q, num_orientations: int):
    """Max over each orientation's l_q q-channels: [..., O·l_q] -> [..., O]."""
    return q.reshape(*q.shape[:-1], num_orientations, -1).max(axis=-1)


class VIN(OptimisedPlannerBase):
    """VIN planner: ``apply({'params': p}, mazes [B,S,S], goal_maps [B,O,S,S])`` -> [B,A,O,S,S].

    With ``return_intermediates=True`` also returns ``{"v": [K,B,O,S,S]}`` (float32).

    ``impl`` (same maths, speed only; see ``PlannerConfig.impl``): "custom" computes each conv
    as patches·kernel and back-propagates through the max by hand, sparsely
    (:mod:`jgppn.models.vin_sparse`); "autodiff" is the same forward differentiated by JAX;
    "conv" is the readable form, each q-conv by ``lax.conv_general_dilated``
    (:func:`~jgppn.models.common.conv2d_lax`), differentiated by JAX; "auto" (default) is
    "custom" on CPU and "conv" elsewhere (:func:`~jgppn.models.config.resolve_impl`, at trace
    time). Only the recurrence differs: in every form the stem is one composed conv pair of
    patch matmuls (:func:`~jgppn.models.common.conv2d_pair`) and the 1×1 policy a dense.
    "reference" is :class:`jgppn.models.reference.ReferenceVIN` (``lax.conv`` everywhere),
    which ``make_planner`` builds.

    ``remat`` (memory only, see :mod:`jgppn.models.remat`): 0 off; n ≥ 1 runs the K−1 value
    updates as segments of n (the last one shorter when n does not divide K−1), each under
    ``jax.checkpoint``; -1 uses n = round(√K). For "autodiff" and "conv" the backward pass
    would otherwise keep each step's [N, l_q·O] q-map. "custom"'s hand-written backward pass
    keeps only v^k and the argmax channel per step (2·O numbers per cell), but for every one
    of the K steps; with remat each segment is one call of that sparse recurrence
    (:func:`~jgppn.models.vin_sparse.value_segmented`), so memory becomes K/n carries plus n
    steps' (v, channel) pairs (at n = √K: 2√K maps instead of 2K).
    ``return_intermediates`` (no gradients taken) ignores ``remat`` too.

    ``highway=Highway(actions, lengths, J)`` (:mod:`jgppn.models.highway`) returns
    ``(logits, H)``: the same logits and the highway sum H (float32 []) of layers J, 2J, .. ≤ K,
    layer n the policy of the q-map built from v^n, summed inside the scan. That path is
    differentiated by JAX in every form ("custom" runs its forward as "autodiff") and
    checkpointed per ``remat`` like the others.
    """

    f: int = 5
    l_q: int = 600
    impl: str = "auto"

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
        o, f, cq, dt = self.num_orientations, self.f, self.l_q * self.num_orientations, self.dtype
        x, r = reward_stem(mazes, goal_maps, o, self.l_h, dt)
        grid = x.shape[:3]
        wq = self.param("q", torch_init(o * f * f), (f, f, o, cq)).astype(dt)
        w = self.param("w", nn.initializers.zeros_init(), (f, f, o, cq)).astype(dt)

        impl = module_impl(self.impl)
        pi = Conv(self.num_actions * o, 1, cq, use_bias=False, dtype=dt, name="policy")
        if highway is not None:
            if return_intermediates:
                raise ValueError("return_intermediates and highway cannot be combined")
            return self._highway(r, wq, w, grid, impl, pi, highway)
        if impl == "conv":
            q, vs = self._conv_recurrence(r.astype(dt), wq, w, return_intermediates)
        else:  # "custom" or "autodiff"
            pr = flat_patches(r.reshape(-1, o), grid, f, dt)
            wq, w = wq.reshape(-1, cq), w.reshape(-1, cq)
            args = (pr, wq, w, self.k, grid, f, o, self.unroll)
            segment = segment_length(self.remat, self.k)
            if return_intermediates:
                q, vs = value_maps(*args)
            elif impl == "autodiff":
                q, vs = value_autodiff(*args, segment), None
            elif segment:
                q, vs = value_segmented(*args, segment), None
            else:
                q, vs = value_recurrence(*args), None
            q = q.reshape(*grid, cq)
            vs = None if vs is None else vs.reshape(self.k, *grid, o)
        logits = to_logits(pi(q), self.num_actions, o)
        if not return_intermediates:
            return logits
        return logits, {"v": jnp.transpose(vs, (0, 1, 4, 2, 3)).astype(jnp.float32)}

    def _highway(self, r, wq, w, grid, impl, pi, highway):
        """(logits, highway sum): the recurrence with the highway sum in its scan carry."""
        o, f, cq, dt = self.num_orientations, self.f, self.l_q * self.num_orientations, self.dtype
        if impl == "conv":  # v [B,S,S,O]
            q_r = conv2d_lax(r.astype(dt), wq)

            def qmap(v):
                return q_r + conv2d_lax(v.astype(dt), w)
        else:  # "custom" and "autodiff": patch matmuls, v [N,O]
            pr = flat_patches(r.reshape(-1, o), grid, f, dt)
            q_r, w_flat = dense(pr, wq.reshape(-1, cq)), w.reshape(-1, cq)

            def qmap(v):
                return q_r + dense(flat_patches(v, grid, f, dt), w_flat)

        k_pi = pi.weights()[0][0, 0].astype(dt)

        def logits_of(v):
            q = qmap(v).reshape(*grid, cq)
            return to_logits(dense(q.astype(dt), k_pi), self.num_actions, o)

        v, term = highway_steps(lambda v: channel_max(qmap(v), o), logits_of,
                                channel_max(q_r, o), self.k - 1, 1, highway,
                                segment_length(self.remat, self.k), self.unroll)
        return to_logits(pi(qmap(v).reshape(*grid, cq)), self.num_actions, o), term

    def _conv_recurrence(self, r, wq, w, keep):
        """The recurrence with ``lax.conv`` for each q-conv: -> (final q [B,S,S,l_q·O],
        v maps [K,B,S,S,O] or None)."""
        o = self.num_orientations
        q_r = conv2d_lax(r, wq)  # fixed over iterations

        def body(v, _):
            v_next = channel_max(q_r + conv2d_lax(v.astype(self.dtype), w), o)
            return v_next, (v_next if keep else None)

        v1 = channel_max(q_r, o)
        if keep:
            v, vs = jax.lax.scan(body, v1, None, length=self.k - 1, unroll=self.unroll)
        else:
            def run(v, n):
                return jax.lax.scan(body, v, None, length=n, unroll=self.unroll)[0]

            v = checkpointed_steps(run, v1, self.k - 1, segment_length(self.remat, self.k))
        q = q_r + conv2d_lax(v.astype(self.dtype), w)
        return q, (jnp.concatenate([v1[None], vs], axis=0) if keep else None)
