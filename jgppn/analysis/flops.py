"""Matrix-multiply FLOPs of a JAX function, counted from its jaxpr.

XLA's ``cost_analysis`` counts a loop body once, whatever its trip count, so it cannot say how
much matmul work a training epoch (a ``lax.scan`` over batches, micro-batches and K planner
steps) does. :func:`matmul_flops` walks the jaxpr instead: every ``dot_general`` and
``conv_general_dilated`` costs 2 FLOPs per multiply-add, a ``scan`` multiplies its body by its
length, a ``cond`` costs its dearest branch, and nested calls (``jit``, ``custom_vjp``,
``remat``, ...) are followed. Gradients are counted as traced, so ``jax.grad`` of a function
includes its backward matmuls. Dividing by a measured GFLOP/s rate bounds how fast the
function can run on that machine.
"""

from __future__ import annotations

import math

import jax
from jax.extend.core import ClosedJaxpr, Jaxpr


def matmul_flops(fn, *args, static_argnums: tuple[int, ...] = (), **kwargs) -> int:
    """FLOPs (2 per multiply-add) of every matrix multiply and convolution ``fn(*args)`` runs.

    Arguments are traced abstractly (``jax.ShapeDtypeStruct`` works), nothing is computed.
    Raises ``ValueError`` for a ``while_loop`` that contains matmuls: its trip count is not
    known before it runs.
    """
    closed = jax.make_jaxpr(fn, static_argnums=static_argnums)(*args, **kwargs)
    return _jaxpr_flops(closed.jaxpr)


def _jaxpr_flops(jaxpr: Jaxpr) -> int:
    return sum(_eqn_flops(eqn) for eqn in jaxpr.eqns)


def _eqn_flops(eqn) -> int:
    name = eqn.primitive.name
    if name == "dot_general":
        (contract, _), _ = eqn.params["dimension_numbers"]
        lhs_shape = eqn.invars[0].aval.shape
        depth = math.prod(lhs_shape[d] for d in contract)
        return 2 * math.prod(eqn.outvars[0].aval.shape) * depth
    if name == "conv_general_dilated":
        rhs_spec = eqn.params["dimension_numbers"].rhs_spec  # (out feature, in feature, *space)
        rhs_shape = eqn.invars[1].aval.shape
        depth = math.prod(rhs_shape[d] for d in rhs_spec[1:])
        return 2 * math.prod(eqn.outvars[0].aval.shape) * depth
    if name == "scan":
        return eqn.params["length"] * _jaxpr_flops(eqn.params["jaxpr"].jaxpr)
    if name == "cond":
        return max(_jaxpr_flops(branch.jaxpr) for branch in eqn.params["branches"])
    if name == "while":
        body = _jaxpr_flops(eqn.params["body_jaxpr"].jaxpr)
        if body:
            raise ValueError(f"a while_loop does {body} matmul FLOPs per iteration, and its "
                             f"trip count is unknown until it runs; use lax.scan or a "
                             f"fori_loop with static bounds")
        return 0
    return sum(_jaxpr_flops(sub) for sub in _subjaxprs(eqn.params))


def _subjaxprs(params: dict):
    """The jaxprs a call-like primitive runs (``jit``, ``custom_vjp_call``, ``remat``, ...)."""
    for value in params.values():
        for item in value if isinstance(value, tuple | list) else (value,):
            if isinstance(item, ClosedJaxpr):
                yield item.jaxpr
            elif isinstance(item, Jaxpr):
                yield item
