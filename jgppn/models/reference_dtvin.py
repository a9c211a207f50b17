"""DT-VIN written plainly: a Python loop over the K steps (no scan), ``lax.conv`` for the
stem and the transition conv, and each window sum spelt out as F·F shifted slices.

The same parameters as :class:`jgppn.models.dtvin.DTVIN` (same names, shapes and
initialisers), so either module applies the other's; the equations are in
:mod:`jgppn.models.dtvin`. For checking the optimised module (unrolled: compile time grows
with K), not for training.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import Conv, PlannerBase, to_logits
from jgppn.models.highway import Highway, check_every, layer_term
from jgppn.models.reference import conv, reward_map, value_max


def window_sum(t, s):
    """Q(i,j,c) = Σ_{u,v,o'} t[b,i,j,c,u,v,o'] · s[b, i+u−F//2, j+v−F//2, o'] (s zero off
    the grid): t [B,S,S,C,F,F,O], s [B,S,S,O] -> float32 [B,S,S,C]."""
    f = t.shape[4]
    p, s1, s2 = f // 2, s.shape[1], s.shape[2]
    sp = jnp.pad(s, ((0, 0), (p, p), (p, p), (0, 0)))
    out = 0.0
    for u in range(f):
        for v in range(f):
            out = out + jnp.einsum("bijco,bijo->bijc", t[:, :, :, :, u, v],
                                   sp[:, u:u + s1, v:v + s2],
                                   precision=jax.lax.Precision.HIGHEST)
    return out


class ReferenceDTVIN(PlannerBase):
    """DT-VIN, plainly: ``apply({'params': p}, mazes, goal_maps)`` -> logits [B,A,O,S,S];
    ``return_intermediates=True`` also gives ``{"v": [K,B,O,S,S]}``; ``highway=Highway(..)``
    gives ``(logits, H)`` with H summed in the Python loop (:mod:`jgppn.models.highway`)."""

    f: int = 3
    l_q: int = 4
    hyper_kernel: int = 3

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
        o, f, dt, a = self.num_orientations, self.f, self.dtype, self.num_actions
        cq = self.l_q * o
        x, r = reward_map(mazes, goal_maps, o, self.l_h, dt)  # X [B,S,S,O+1], R̄ [B,S,S,O]
        k_t, b_t = Conv(cq * f * f * o, self.hyper_kernel, o + 1, name="transition").weights()
        logits_t = conv(x, k_t, b_t, dtype=dt)
        b, s1, s2, _ = logits_t.shape
        t = jax.nn.softmax(logits_t.reshape(b, s1, s2, cq, f * f * o), axis=-1)
        t = t.reshape(b, s1, s2, cq, f, f, o)  # T [B,S,S,C,F,F,O]
        k_pi, _ = Conv(a * o, 1, cq, use_bias=False, name="policy").weights()

        def logits_of(q):
            return to_logits(conv(q, k_pi, dtype=dt), a, o)

        every = None if highway is None else check_every(highway.every)
        v = jnp.zeros_like(r)  # V^0
        vs, term = [], jnp.float32(0.0)
        for _ in range(self.k):
            v = value_max(window_sum(t, r + v), o)  # V^n
            vs.append(v)
            n = len(vs)
            if every is not None and n % every == 0:  # layer n reads Q^(n+1)
                term = term + layer_term(logits_of(window_sum(t, r + v)), highway, n)
        logits = logits_of(window_sum(t, r + v))
        if highway is not None:
            return logits, term
        if not return_intermediates:
            return logits
        return logits, {"v": jnp.transpose(jnp.stack(vs), (0, 1, 4, 2, 3))}
