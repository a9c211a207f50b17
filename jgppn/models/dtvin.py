"""Dynamic-Transition VIN (DT-VIN; Wang et al., "Scaling Value Iteration Networks to 5000
Layers", ICML 2025): VIN with a transition kernel per cell, predicted from the maze.

No code of the paper was available; the model below follows its stated equations as
summarised by secondary sources, and the points marked *inferred* are choices of this
implementation.

Symbols: X = concat(maze, goal map) [B,S,S,O+1]; R the reward map [B,S,S,O]; V the value map
[B,S,S,O]; Q the latent action-value map [B,S,S,l_q·O] (l_q latent actions per orientation,
orientation-major channels ``o·l_q + a`` as VIN's q); F the odd window size; P(·) the F×F
zero-padded patches of a map, index ``(u·F+v)·O + o'``
(:func:`~jgppn.models.common.extract_patches` order); K the depth.

- Stem, VIN's: R = Conv1×1(Conv3×3(X) + b) (layers ``h``, ``r``; no nonlinearity between).
- Transition kernel: a conv of the observation gives, at every cell (i, j) and for every
  latent action c = (o, a), logits over the window; a softmax over the window normalises them:

      T(i,j,c,·) = softmax_{(u,v,o')} ConvH×H(X)(i, j, c, u, v, o')      [B,S,S,l_q·O,F·F·O]

  (layer ``transition``, bias; H = ``hyper_kernel``, default 3). *Inferred*: the conv reads X
  (maze and goal map, VIN's input) rather than the maze alone; with O > 1 the window spans
  every orientation of the neighbouring cells (for O = 1 it is the paper's F×F window); the
  window's off-grid entries, where R + V is zero, take part in the softmax.
- Recurrence, V^0 = 0 and for n = 1..K:

      Q^n(i,j,c) = Σ_{u,v,o'} T(i,j,c,u,v,o') · P(R + V^{n−1})(i,j,(u·F+v)·O+o')
      V^n(i,j,o) = max_a Q^n(i,j,o·l_q+a)

  a convex combination of the neighbours' reward plus value (no discount), then VIN's max;
  the max passes its gradient to the first maximal channel (as PyTorch's max).
- Readout, VIN's: logits = Conv1×1(Q^{K+1}) (``policy``, no bias), Q^{K+1} the q-map built
  from V^K, at every cell: K value maps, K+1 q-maps. Layer n's policy (the highway loss,
  :mod:`jgppn.models.highway`) is the same readout of Q^{n+1}.

Compute: T is fixed over the K steps; a step is one patch extraction and a per-cell
``[l_q·O, F·F·O] x [F·F·O]`` product, differentiated by JAX. Every ``impl`` ("custom",
"conv", "autodiff") is that same code: the recurrence is not a convolution. A backward step
keeps the step's patches and the max's channel (F·F·O + O numbers per cell); ``remat``
checkpoints the K−1 updates in segments (see :mod:`jgppn.models.remat`), -1 in segments of
round(√K). The plain version is :class:`jgppn.models.reference_dtvin.ReferenceDTVIN`.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import (
    Conv,
    OptimisedPlannerBase,
    dense,
    reward_stem,
    to_logits,
)
from jgppn.models.config import module_impl
from jgppn.models.highway import Highway, highway_steps
from jgppn.models.remat import checkpointed_steps, segment_length
from jgppn.models.vin_sparse import flat_patches

__all__ = ["DTVIN", "first_max"]


def first_max(q, num_orientations: int):
    """Max over each orientation's l_q channels, [N, O·l_q] -> [N, O], read at the first
    maximal channel (so the gradient goes to that channel alone)."""
    q = q.reshape(q.shape[0], num_orientations, -1)
    best = jnp.argmax(q, axis=-1)[..., None]
    return jnp.take_along_axis(q, best, axis=-1)[..., 0]


class DTVIN(OptimisedPlannerBase):
    """DT-VIN planner: ``apply({'params': p}, mazes [B,S,S], goal_maps [B,O,S,S])`` ->
    float32 logits [B,A,O,S,S] (see the module docstring for the equations).

    ``l_q``: latent actions per orientation (T holds ``l_q·O·F·F·O`` numbers per cell, so keep
    it small); ``hyper_kernel``: the transition conv's odd receptive field over X.
    With ``return_intermediates=True`` also returns ``{"v": [K,B,O,S,S]}`` (V^1..V^K).
    With ``highway=Highway(actions, lengths, J)`` returns ``(logits, H)``, H the highway sum
    (float32 [], :mod:`jgppn.models.highway`) of layers J, 2J, .. ≤ K; the logits are the same.
    ``impl`` is accepted for every planner's sake and changes nothing (the module docstring).
    """

    f: int = 3
    l_q: int = 4
    impl: str = "auto"
    hyper_kernel: int = 3

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False,
                 highway: Highway | None = None):
        o, f, dt = self.num_orientations, self.f, self.dtype
        cq, taps = self.l_q * o, f * f * o
        module_impl(self.impl)  # validates; every form is this code
        if return_intermediates and highway is not None:
            raise ValueError("return_intermediates and highway cannot be combined")
        x, r = reward_stem(mazes, goal_maps, o, self.l_h, dt)
        grid = x.shape[:3]
        r = r.reshape(-1, o)  # R [N,O] float32
        t = Conv(cq * taps, self.hyper_kernel, o + 1, dtype=dt, name="transition")(x)
        t = jax.nn.softmax(t.reshape(-1, cq, taps), axis=-1).astype(dt)  # T [N,C,taps]

        def qmap(v):
            """Q from V^(n−1) [N,O] float32: [N, l_q·O] float32."""
            p = flat_patches(r + v, grid, f, dt)  # P(R + V) [N, taps]
            return jnp.einsum("nck,nk->nc", t, p, preferred_element_type=jnp.float32)

        def step(v):
            return first_max(qmap(v), o)

        pi = Conv(self.num_actions * o, 1, cq, use_bias=False, dtype=dt, name="policy")
        k_pi = pi.weights()[0][0, 0].astype(dt)

        def logits_of(v):
            q = qmap(v).reshape(*grid, cq)
            return to_logits(dense(q.astype(dt), k_pi), self.num_actions, o)

        v1 = step(jnp.zeros_like(r))
        segment = segment_length(self.remat, self.k)
        vs = term = None
        if return_intermediates:
            v, later = jax.lax.scan(lambda v, _: _keep(step, v), v1, None,
                                    length=self.k - 1, unroll=self.unroll)
            vs = jnp.concatenate([v1[None], later], axis=0)
        elif highway is not None:
            v, term = highway_steps(step, logits_of, v1, self.k - 1, 1, highway, segment,
                                    self.unroll)
        else:
            def run(v, n):
                return jax.lax.scan(lambda v, _: (step(v), None), v, None, length=n,
                                    unroll=self.unroll)[0]

            v = checkpointed_steps(run, v1, self.k - 1, segment)
        logits = to_logits(pi(qmap(v).reshape(*grid, cq)), self.num_actions, o)
        if highway is not None:
            return logits, term
        if not return_intermediates:
            return logits
        vs = vs.reshape(self.k, *grid, o)
        return logits, {"v": jnp.transpose(vs, (0, 1, 4, 2, 3)).astype(jnp.float32)}


def _keep(step, v):
    """One update that also emits the new map (a scan body keeping the value maps)."""
    v = step(v)
    return v, v
