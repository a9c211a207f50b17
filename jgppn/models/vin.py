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
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import (
    Conv,
    conv2d_lax,
    conv2d_pair,
    dense,
    extract_patches,
    fold_patches,
    planner_inputs,
    to_logits,
    torch_init,
)
from jgppn.models.config import module_impl
from jgppn.models.remat import checkpointed_steps, segment_length


def channel_max(q, num_orientations: int):
    """Max over each orientation's l_q q-channels: [..., O·l_q] -> [..., O]."""
    return q.reshape(*q.shape[:-1], num_orientations, -1).max(axis=-1)


def _max_argmax(q, o):
    """[N, O·l_q] -> (max [N,O], first argmax [N,O] int32) per orientation."""
    q = q.reshape(q.shape[0], o, -1)
    l_q = q.shape[-1]
    v = q.max(axis=-1)
    # argmax as a second float max (l_q − j where q hits the max): XLA's variadic argmax
    # reduce is much slower on CPU than two plain max reductions (experiments/PERFORMANCE.md).
    rank = jnp.where(q == v[..., None], jnp.arange(l_q, 0, -1, dtype=jnp.float32), 0.0)
    return v, (l_q - rank.max(axis=-1)).astype(jnp.int32)


def _patches(v, grid, f, dt):
    """[N,C] maps -> [N, F·F·C] patches (extract_patches order)."""
    p = extract_patches(v.reshape(*grid, -1).astype(dt), f)
    return p.reshape(v.shape[0], -1)


def _value_fwd(pr, wq, w, k, grid, f, o, unroll):
    """The K value maps and the final q, from patches of r [N,F·F·O] and flat kernels
    ``wq, w [F·F·O, l_q·O]``: -> (q_final [N,l_q·O] f32, residuals, v¹..v^K [K,N,O])."""
    dt = w.dtype
    q_r = dense(pr, wq)

    def body(v, _):
        v_next, idx = _max_argmax(q_r + dense(_patches(v, grid, f, dt), w), o)
        return v_next, (v, idx)

    v1, idx1 = _max_argmax(q_r, o)
    v, (vs, idxs) = jax.lax.scan(body, v1, None, length=k - 1, unroll=unroll)
    q = q_r + dense(_patches(v, grid, f, dt), w)
    return q, (pr, wq, w, idx1, vs, idxs, v), jnp.concatenate([vs, v[None]], axis=0)


def _value_autodiff(pr, wq, w, k, grid, f, o, unroll, segment):
    """:func:`_value_fwd`'s q_final (the same maths, for JAX to differentiate), its K−1
    updates checkpointed every ``segment`` steps (0: not at all, see
    :func:`~jgppn.models.remat.checkpointed_steps`)."""
    q_r = dense(pr, wq)

    def run(v, n):
        def body(v, _):
            return _max_argmax(q_r + dense(_patches(v, grid, f, w.dtype), w), o)[0], None

        return jax.lax.scan(body, v, None, length=n, unroll=unroll)[0]

    v = checkpointed_steps(run, _max_argmax(q_r, o)[0], k - 1, segment)
    return q_r + dense(_patches(v, grid, f, w.dtype), w)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5, 6, 7))
def value_recurrence(pr, wq, w, k: int, grid: tuple, f: int, o: int, unroll: int):
    """Final q [N, l_q·O] of the VIN recurrence (see :func:`_value_fwd`).

    The backward pass uses that each max passes its gradient to one channel (the first
    maximal one, as PyTorch's max does): per iteration it gathers kernel rows and
    scatter-adds into the kernel gradients instead of materialising dense [N, l_q·O] maps.
    """
    return _value_fwd(pr, wq, w, k, grid, f, o, unroll)[0]


def _value_vjp_fwd(pr, wq, w, k, grid, f, o, unroll):
    q, saved, _ = _value_fwd(pr, wq, w, k, grid, f, o, unroll)
    return q, saved


def _value_vjp_bwd(k, grid, f, o, unroll, saved, dq):
    pr, wq, w, idx1, vs, idxs, v_last = saved
    dt, l_q = w.dtype, w.shape[1] // o
    wq_t, w_t = wq.T.astype(jnp.float32), w.T.astype(jnp.float32)
    pr32 = pr.astype(jnp.float32)
    offsets = jnp.arange(o, dtype=jnp.int32) * l_q

    def sparse_step(dv, idx, p_in, acc):
        """Adjoint of one max with cotangent dv [N,O] at channels idx [N,O]."""
        dwq_t, dw_t, dpr = acc
        cols = (idx + offsets).reshape(-1)
        dvf = dv.reshape(-1, 1)
        dwq_t = dwq_t.at[cols].add(dvf * jnp.repeat(pr32, o, axis=0))
        dpr = dpr + jnp.einsum("no,nop->np", dv, wq_t[cols].reshape(*idx.shape, -1))
        dv_in = None
        if p_in is not None:
            dw_t = dw_t.at[cols].add(dvf * jnp.repeat(p_in, o, axis=0))
            dp = jnp.einsum("no,nop->np", dv, w_t[cols].reshape(*idx.shape, -1))
            dv_in = fold_patches(dp.reshape(*grid, -1), f).reshape(dv.shape[0], o)
        return dv_in, (dwq_t, dw_t, dpr)

    # The final q: a dense cotangent.
    p_last = _patches(v_last, grid, f, jnp.float32)
    acc = (dense(dq.T, pr32).astype(jnp.float32), dense(dq.T, p_last), dense(dq, wq_t))
    dv = fold_patches(dense(dq, w_t).reshape(*grid, -1), f).reshape(-1, o)

    def body(carry, xs):
        dv, acc = carry
        v_in, idx = xs
        return sparse_step(dv, idx, _patches(v_in, grid, f, jnp.float32), acc), None

    (dv, acc), _ = jax.lax.scan(body, (dv, acc), (vs, idxs), reverse=True, unroll=unroll)
    _, (dwq_t, dw_t, dpr) = sparse_step(dv, idx1, None, acc)
    return dpr.astype(dt), dwq_t.T.astype(dt), dw_t.T.astype(dt)


value_recurrence.defvjp(_value_vjp_fwd, _value_vjp_bwd)


class VIN(nn.Module):
    """VIN planner: ``apply({'params': p}, mazes [B,S,S], goal_maps [B,O,S,S])`` -> [B,A,O,S,S].

    With ``return_intermediates=True`` also returns ``{"v": [K,B,O,S,S]}`` (float32).

    ``impl`` (same maths, speed only; see ``PlannerConfig.impl``): "custom" computes each conv
    as patches·kernel and back-propagates through the max by hand (sparse); "autodiff" is the
    same forward differentiated by JAX; "conv" is the textbook form, each q-conv by
    ``lax.conv_general_dilated``, differentiated by JAX; "auto" (default) is "custom" on CPU
    and "conv" elsewhere (:func:`~jgppn.models.config.resolve_impl`, at trace time). The stem
    (a composed conv pair) and the 1×1 policy are the same in every form. "reference" is
    :class:`jgppn.models.reference.ReferenceVIN`, which ``make_planner`` builds.

    ``remat`` (memory only, see :mod:`jgppn.models.remat`): 0 off; n ≥ 1 runs the K−1 value
    updates as segments of n (the last one shorter when n does not divide K−1), each under
    ``jax.checkpoint``; -1 uses n = round(√K). It applies to "autodiff" and "conv", whose
    backward passes would otherwise keep each step's [N, l_q·O] q-map. "custom" ignores it:
    its hand-written backward pass already keeps only v^k and the argmax channel per step
    (2·O numbers per cell, what a checkpoint would keep anyway), never a q-map.
    ``return_intermediates`` (no gradients taken) ignores ``remat`` too.
    """

    num_actions: int
    num_orientations: int
    k: int = 20
    f: int = 5
    l_h: int = 150
    l_q: int = 600
    dtype: jnp.dtype = jnp.float32
    unroll: int = 1
    impl: str = "auto"
    remat: int = 0

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False):
        o, f, cq, dt = self.num_orientations, self.f, self.l_q * self.num_orientations, self.dtype
        x = planner_inputs(mazes, goal_maps, o, dt)
        grid = x.shape[:3]
        k_h, b_h = Conv(self.l_h, 3, o + 1, name="h").weights()
        k_r, _ = Conv(o, 1, self.l_h, use_bias=False, name="r").weights()
        r = conv2d_pair(x, k_h, b_h, k_r, dt)  # Conv1x1(Conv3x3(x)): no nonlinearity between
        wq = self.param("q", torch_init(o * f * f), (f, f, o, cq)).astype(dt)
        w = self.param("w", nn.initializers.zeros_init(), (f, f, o, cq)).astype(dt)

        impl = module_impl(self.impl)
        if impl == "conv":
            q, vs = self._conv_recurrence(r.astype(dt), wq, w, return_intermediates)
        else:  # "custom" or "autodiff"
            pr = _patches(r.reshape(-1, o), grid, f, dt)
            wq, w = wq.reshape(-1, cq), w.reshape(-1, cq)
            args = (pr, wq, w, self.k, grid, f, o, self.unroll)
            segment = segment_length(self.remat, self.k)
            if return_intermediates:
                q, _, vs = _value_fwd(*args)
            elif impl == "autodiff":
                q, vs = _value_autodiff(*args, segment), None
            else:
                q, vs = value_recurrence(*args), None
            q = q.reshape(*grid, cq)
            vs = None if vs is None else vs.reshape(self.k, *grid, o)
        pi = Conv(self.num_actions * o, 1, cq, use_bias=False, dtype=dt, name="policy")
        logits = to_logits(pi(q), self.num_actions, o)
        if not return_intermediates:
            return logits
        return logits, {"v": jnp.transpose(vs, (0, 1, 4, 2, 3)).astype(jnp.float32)}

    def _conv_recurrence(self, r, wq, w, keep):
        """Textbook form with ``lax.conv``: -> (final q [B,S,S,l_q·O], v maps or None)."""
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
