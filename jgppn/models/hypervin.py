"""Hyper-VIN (GPPN paper, appendix): a VIN whose recurrent convolution is untied per cell and
predicted from the maze.

Same stem (h, r), max over q-channels, K and channel orders as :mod:`jgppn.models.vin`. A
hypernetwork on X = concat(maze, goal map) predicts, at every cell (i, j), one kernel
``W[i,j]`` of shape ``[F·F·2O, l_q·O]``:

    hyper = ReLU(Conv3×3(O+1 → l_h, bias)(X));  W = Conv1×1(l_h → F·F·2O·l_q·O, bias)(hyper)

Rows ``(u·F+v)·O + c`` (the :func:`extract_patches` order) of the first ``F·F·O`` rows are W_R
(applied to r), the remaining ``F·F·O`` rows W_V (applied to v); columns are q-channels in the
VIN's orientation-major order. Then, with P(·) the F×F patches of a map,

    q_R = P(r)·W_R (fixed), v¹ = max(q_R), v^{k+1} = max(q_R + P(v^k)·W_V), q = q_R + P(v^K)·W_V.

All parameters use PyTorch default init. The per-cell kernels cost S²·F²·2O·l_q·O numbers per
maze, so keep ``l_q`` small (the paper halved the hidden sizes and used F=3 for this model).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import (
    Conv,
    OptimisedPlannerBase,
    conv2d_pair,
    extract_patches,
    planner_inputs,
    to_logits,
)
from jgppn.models.remat import checkpointed_steps, segment_length
from jgppn.models.vin import channel_max


def patch_matmul(patches, kernels):
    """Per-cell matmul: [B,S,S,P] x [B,S,S,P,C] -> [B,S,S,C] (float32).

    Written as a broadcast product and a sum over P (one fused loop); the equivalent batched
    dot (B·S·S batches of [1,P]x[P,C]) took twice as long to compile on CPU.
    """
    prod = patches[..., :, None].astype(jnp.float32) * kernels.astype(jnp.float32)
    return prod.sum(axis=-2)


class HyperVIN(OptimisedPlannerBase):
    """Hyper-VIN planner; same call signature and outputs as :class:`~jgppn.models.vin.VIN`.

    ``remat`` (memory only, see :mod:`jgppn.models.remat`): 0 off; n ≥ 1 runs the K−1 value
    updates as segments of n (the last one shorter when n does not divide K−1), each under
    ``jax.checkpoint`` (JAX differentiates each segment's scan); -1 uses n = round(√K).
    ``return_intermediates`` (no gradients taken) ignores it.
    """

    f: int = 3
    l_q: int = 32

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False):
        o, f, dt = self.num_orientations, self.f, self.dtype
        cq, taps = self.l_q * o, f * f * o
        x = planner_inputs(mazes, goal_maps, o, dt)
        k_h, b_h = Conv(self.l_h, 3, o + 1, name="h").weights()
        k_r, _ = Conv(o, 1, self.l_h, use_bias=False, name="r").weights()
        r = conv2d_pair(x, k_h, b_h, k_r, dt)  # Conv1x1(Conv3x3(x)): no nonlinearity between

        hyper = nn.relu(Conv(self.l_h, 3, o + 1, dtype=dt, name="hyper_hidden")(x))
        w = Conv(2 * taps * cq, 1, self.l_h, dtype=dt, name="hyper_out")(hyper)
        w = w.reshape(*w.shape[:3], 2 * taps, cq).astype(dt)
        w_r, w_v = w[..., :taps, :], w[..., taps:, :]

        q_r = patch_matmul(extract_patches(r.astype(dt), f), w_r)

        def q_of(v):
            return q_r + patch_matmul(extract_patches(v.astype(dt), f), w_v)

        def step(v, _):
            v = channel_max(q_of(v), o)
            return v, v

        v1 = channel_max(q_r, o)
        if return_intermediates:
            v, vs = jax.lax.scan(step, v1, None, length=self.k - 1, unroll=self.unroll)
        else:
            def run(v, n):
                return jax.lax.scan(step, v, None, length=n, unroll=self.unroll)[0]

            v = checkpointed_steps(run, v1, self.k - 1, segment_length(self.remat, self.k))
        pi = Conv(self.num_actions * o, 1, cq, use_bias=False, dtype=dt, name="policy")
        logits = to_logits(pi(q_of(v)), self.num_actions, o)
        if not return_intermediates:
            return logits
        vs = jnp.concatenate([v1[None], vs], axis=0)
        return logits, {"v": jnp.transpose(vs, (0, 1, 4, 2, 3)).astype(jnp.float32)}
