"""VIN's value recurrence as patch matmuls with a sparse backward pass (``impl`` "custom"
and "autodiff").

The maths is :class:`~jgppn.models.vin.VIN`'s (the paper's eq. 1): with P(·) the F×F patches
of a map (:func:`~jgppn.models.common.extract_patches` order), the flat kernels
W^R = ``wq`` and W^V = ``w`` [F·F·O, l_q·O] and ``max`` over each orientation's l_q channels,

    q_R = P(R̄)·W^R (fixed),   v¹ = max(q_R),   v^(k+1) = max(q_R + P(v^k)·W^V),
    q = q_R + P(v^K)·W^V,

on rows N = B·S·S. What this module changes is only how it is computed: each q-conv is a
patch matmul, the argmax is a second float max (:func:`_max_argmax`), and
:func:`value_recurrence` has a hand-written backward pass (a custom VJP) that uses that each
max passes its gradient to one channel. The measurements behind these choices are in
experiments/bench/PERFORMANCE.md; the model itself and its readable ``impl="conv"`` form are in
:mod:`jgppn.models.vin`.

Hyper-VIN (:mod:`jgppn.models.hypervin`) runs the same recurrence with per-cell kernels: it
passes its per-cell product as :func:`value_forward`'s ``apply`` and its own backward pass to
:func:`sparse_recurrence`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jgppn.models.common import dense, extract_patches, fold_patches
from jgppn.models.remat import checkpointed_steps


def _max_argmax(q, o):
    """[N, O·l_q] -> (max [N,O], first argmax [N,O] int32) per orientation."""
    q = q.reshape(q.shape[0], o, -1)
    l_q = q.shape[-1]
    v = q.max(axis=-1)
    # argmax as a second float max (l_q − j where q hits the max): XLA's variadic argmax
    # reduce is much slower on CPU than two plain max reductions (experiments/bench/PERFORMANCE.md).
    rank = jnp.where(q == v[..., None], jnp.arange(l_q, 0, -1, dtype=jnp.float32), 0.0)
    return v, (l_q - rank.max(axis=-1)).astype(jnp.int32)


def flat_patches(v, grid, f, dt):
    """[N,C] maps (N = B·S·S rows of ``grid`` = (B, S, S)) -> [N, F·F·C] patches in ``dt``
    (:func:`~jgppn.models.common.extract_patches` order)."""
    p = extract_patches(v.reshape(*grid, -1).astype(dt), f)
    return p.reshape(v.shape[0], -1)


def value_forward(pr, wq, w, k, grid, f, o, unroll, apply=dense):
    """The K value maps and the final q, from patches of r [N,F·F·O] and the kernels ``wq, w``:
    -> (q_final [N,l_q·O] f32, residuals, v¹..v^K [K,N,O]).

    ``apply(patches, kernel)`` is one q-conv: VIN's :func:`~jgppn.models.common.dense` of its
    shared ``[F·F·O, l_q·O]`` kernels, or Hyper-VIN's per-cell product with its
    ``[N, F·F·O, l_q·O]`` ones (:func:`jgppn.models.hypervin.patch_matmul`). The residuals are
    what the hand-written backward passes keep: v¹..v^(K−1) and each max's channel, v^K."""
    dt = w.dtype
    q_r = apply(pr, wq)

    def body(v, _):
        v_next, idx = _max_argmax(q_r + apply(flat_patches(v, grid, f, dt), w), o)
        return v_next, (v, idx)

    v1, idx1 = _max_argmax(q_r, o)
    v, (vs, idxs) = jax.lax.scan(body, v1, None, length=k - 1, unroll=unroll)
    q = q_r + apply(flat_patches(v, grid, f, dt), w)
    return q, (pr, wq, w, idx1, vs, idxs, v), jnp.concatenate([vs, v[None]], axis=0)


def value_autodiff(pr, wq, w, k, grid, f, o, unroll, segment, apply=dense):
    """:func:`value_forward`'s q_final (the same maths, for JAX to differentiate), its K−1
    updates checkpointed every ``segment`` steps (0: not at all, see
    :func:`~jgppn.models.remat.checkpointed_steps`)."""
    q_r = apply(pr, wq)

    def run(v, n):
        def body(v, _):
            return _max_argmax(q_r + apply(flat_patches(v, grid, f, w.dtype), w), o)[0], None

        return jax.lax.scan(body, v, None, length=n, unroll=unroll)[0]

    v = checkpointed_steps(run, _max_argmax(q_r, o)[0], k - 1, segment)
    return q_r + apply(flat_patches(v, grid, f, w.dtype), w)


def sparse_recurrence(backward, apply=dense, doc: str = ""):
    """``f(pr, wq, w, k, grid, f, o, unroll)`` -> :func:`value_forward`'s final q with ``apply``,
    differentiated by ``backward(k, grid, f, o, unroll, residuals, dq)`` -> (dpr, dwq, dw)
    (a :func:`jax.custom_vjp`; the last five arguments static), with docstring ``doc``."""

    @functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5, 6, 7))
    def recurrence(pr, wq, w, k: int, grid: tuple, f: int, o: int, unroll: int):
        return value_forward(pr, wq, w, k, grid, f, o, unroll, apply)[0]

    def forward(pr, wq, w, k, grid, f, o, unroll):
        q, saved, _ = value_forward(pr, wq, w, k, grid, f, o, unroll, apply)
        return q, saved

    recurrence.defvjp(forward, backward)
    recurrence.__doc__ = doc
    return recurrence


def _sparse_step(dv, idx, p_in, acc, pr32, wq_t, w_t, grid, f, o):
    """Adjoint of one max ``v = max(P(r)·W^R + p_in·W^V)`` with cotangent dv [N,O] at the
    channels idx [N,O] (``p_in`` None: the first max, of P(r)·W^R alone): -> (dv_in [N,O] or
    None, acc) with acc = (dW^R.T, dW^V.T, dP(r)) accumulated."""
    dwq_t, dw_t, dpr = acc
    offsets = jnp.arange(o, dtype=jnp.int32) * (wq_t.shape[0] // o)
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


def _value_vjp_bwd(k, grid, f, o, unroll, saved, dq):
    pr, wq, w, idx1, vs, idxs, v_last = saved
    dt = w.dtype
    wq_t, w_t = wq.T.astype(jnp.float32), w.T.astype(jnp.float32)
    pr32 = pr.astype(jnp.float32)
    consts = (pr32, wq_t, w_t, grid, f, o)

    # The final q: a dense cotangent.
    p_last = flat_patches(v_last, grid, f, jnp.float32)
    acc = (dense(dq.T, pr32).astype(jnp.float32), dense(dq.T, p_last), dense(dq, wq_t))
    dv = fold_patches(dense(dq, w_t).reshape(*grid, -1), f).reshape(-1, o)

    def body(carry, xs):
        dv, acc = carry
        v_in, idx = xs
        return _sparse_step(dv, idx, flat_patches(v_in, grid, f, jnp.float32), acc,
                            *consts), None

    (dv, acc), _ = jax.lax.scan(body, (dv, acc), (vs, idxs), reverse=True, unroll=unroll)
    _, (dwq_t, dw_t, dpr) = _sparse_step(dv, idx1, None, acc, *consts)
    return dpr.astype(dt), dwq_t.T.astype(dt), dw_t.T.astype(dt)


@functools.partial(jax.custom_vjp, nondiff_argnums=(4, 5, 6, 7, 8))
def value_updates(v, pr, wq, w, n: int, grid: tuple, f: int, o: int, unroll: int):
    """v [N,O] after n ≥ 1 updates ``v = max(P(r)·W^R + P(v)·W^V)`` (arguments as
    :func:`value_recurrence`'s): a segment of the recurrence, for ``remat``.

    The backward pass is :func:`value_recurrence`'s sparse one (each max passes its gradient
    to one channel, the first maximal one), keeping v and the max's channel per update.
    """
    return _updates_fwd(v, pr, wq, w, n, grid, f, o, unroll)[0]


def _updates_fwd(v, pr, wq, w, n, grid, f, o, unroll):
    q_r = dense(pr, wq)

    def body(v, _):
        v_next, idx = _max_argmax(q_r + dense(flat_patches(v, grid, f, w.dtype), w), o)
        return v_next, (v, idx)

    v_out, (vs, idxs) = jax.lax.scan(body, v, None, length=n, unroll=unroll)
    return v_out, (pr, wq, w, vs, idxs)


def _updates_bwd(n, grid, f, o, unroll, saved, dv):
    pr, wq, w, vs, idxs = saved
    dt = w.dtype
    wq_t, w_t = wq.T.astype(jnp.float32), w.T.astype(jnp.float32)
    pr32 = pr.astype(jnp.float32)
    consts = (pr32, wq_t, w_t, grid, f, o)
    acc = (jnp.zeros_like(wq_t), jnp.zeros_like(w_t), jnp.zeros_like(pr32))

    def body(carry, xs):
        dv, acc = carry
        v_in, idx = xs
        return _sparse_step(dv, idx, flat_patches(v_in, grid, f, jnp.float32), acc,
                            *consts), None

    (dv, (dwq_t, dw_t, dpr)), _ = jax.lax.scan(body, (dv.astype(jnp.float32), acc),
                                               (vs, idxs), reverse=True, unroll=unroll)
    return dv, dpr.astype(dt), dwq_t.T.astype(dt), dw_t.T.astype(dt)


value_updates.defvjp(_updates_fwd, _updates_bwd)


def first_max(q, o):
    """[N, O·l_q] -> [N, O], the max per orientation read at the first maximal channel (so
    JAX's gradient goes to that one channel, as the sparse backward passes route it)."""
    q = q.reshape(q.shape[0], o, -1)
    return jnp.take_along_axis(q, jnp.argmax(q, axis=-1)[..., None], axis=-1)[..., 0]


def value_segmented(pr, wq, w, k, grid, f, o, unroll, segment):
    """:func:`value_recurrence`'s final q with its K−1 updates checkpointed every ``segment``
    ≥ 1 updates (:func:`~jgppn.models.remat.checkpointed_steps`), each segment one
    :func:`value_updates`: the backward pass keeps v at each segment's start and, for one
    segment at a time, v and the max's channel per update. v¹ and the final q are
    differentiated by JAX."""
    q_r = dense(pr, wq)

    def run(v, n):
        return value_updates(v, pr, wq, w, n, grid, f, o, unroll)

    v = checkpointed_steps(run, first_max(q_r, o), k - 1, segment)
    return q_r + dense(flat_patches(v, grid, f, w.dtype), w)


value_recurrence = sparse_recurrence(_value_vjp_bwd, doc="""Final q [N, l_q·O] of the VIN
    recurrence (see :func:`value_forward`); arguments ``(pr, wq, w, k, grid, f, o, unroll)``.

    The backward pass uses that each max passes its gradient to one channel (the first
    maximal one, as PyTorch's max does): per iteration it gathers kernel rows and
    scatter-adds into the kernel gradients instead of materialising dense [N, l_q·O] maps.
    """)


def value_maps(pr, wq, w, k: int, grid: tuple, f: int, o: int, unroll: int):
    """Forward only, keeping the value maps: -> (q_final [N,l_q·O] float32,
    v¹..v^K [K,N,O]); arguments as :func:`value_recurrence`'s."""
    q, _, vs = value_forward(pr, wq, w, k, grid, f, o, unroll)
    return q, vs
