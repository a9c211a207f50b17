"""Reference ConvGPPN, SymVIN and SymGPPN, written as plainly as their equations.

The same parameters as :mod:`jgppn.models.symplan` (declared by the same functions), computed
another way, to check it:

- the K iterations are a Python loop (no ``lax.scan``, no checkpointing);
- every convolution is ``lax.conv_general_dilated`` at ``Precision.HIGHEST``;
- a group convolution transforms the *input* instead of the filter. With the G-CNN definition
  ``[f ⋆ ψ](x, h) = Σ_{y,k} f(y, k) ψ(h⁻¹(y − x), h⁻¹k)``, substituting y = x + h·u and
  k = h·k' gives ``[f ⋆ ψ](·, h) = T_h[(L_{h⁻¹} f) ⋆ ψ]``: one plain convolution of the
  transformed field with the untransformed filter per output element h, then the output turned
  back (:func:`group_conv`; lifting likewise with a trivial input, :func:`lift_conv`);
- the max over fields is ``jnp.max``, the equivariant head a loop over actions.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jgppn.models.common import planner_inputs, to_logits
from jgppn.models.groups import (
    Group,
    action_orbits,
    action_permutation,
    get_group,
    transform_grid,
    transform_regular,
)
from jgppn.models.reference import conv, lstm_cell
from jgppn.models.symplan import _SymPlanBase, gated_params, symvin_params
from jgppn.worlds.mechanisms import get_mechanism

Array = jax.Array


def lift_conv(x: Array, psi: Array, group: Group) -> Array:
    """Lifting, trivial x [B,S,S,Ci] ⋆ ψ [F,F,Ci,Co] -> regular [B,S,S,Co·|G|]:
    slice h = T_h[(T_{h⁻¹} x) ⋆ ψ]."""
    slices = []
    for h_index, h in enumerate(group.elements):
        h_inv = group.elements[group.inverse[h_index]]
        slices.append(transform_grid(conv(transform_grid(x, h_inv), psi), h))
    return jnp.stack(slices, axis=-1).reshape(*x.shape[:3], -1)


def group_conv(f: Array, psi: Array, group: Group) -> Array:
    """Group convolution, regular f [B,S,S,Ci·|G|] ⋆ ψ [F,F,Ci,|G|,Co] -> [B,S,S,Co·|G|]:
    slice h = T_h[(L_{h⁻¹} f) ⋆ ψ], ψ read as an ordinary [F,F,Ci·|G|,Co] filter."""
    f1, f2, ci, n, co = psi.shape
    flat = psi.reshape(f1, f2, ci * n, co)
    slices = []
    for h_index, h in enumerate(group.elements):
        h_inv = group.elements[group.inverse[h_index]]
        slices.append(transform_grid(conv(transform_regular(f, h_inv, group), flat), h))
    return jnp.stack(slices, axis=-1).reshape(*f.shape[:3], -1)


def _readout(module, y: Array, head) -> Array:
    kernel, pool = head
    a, o = module.num_actions, module.num_orientations
    if pool is None:
        return to_logits(conv(y, kernel[None, None]), a, o)
    group = get_group(module.group)
    mechanism = get_mechanism(module.mechanism)
    z = group_conv(y, kernel, group)  # one regular field per action orbit
    z = z.reshape(*z.shape[:3], -1, group.order)  # [B,S,S,orbits,|G|]
    perm = action_permutation(mechanism, group)
    logits = []
    for action in range(a):
        for orbit, base in enumerate(action_orbits(mechanism, group)):
            carriers = [h for h in range(group.order) if perm[h, base] == action]
            if carriers:  # mean over the elements h with h·base = action
                logits.append(sum(z[..., orbit, h] for h in carriers) / len(carriers))
    return to_logits(jnp.stack(logits, axis=-1), a, o)


class ReferenceSymVIN(_SymPlanBase):
    """:class:`jgppn.models.symplan.SymVIN`, plainly (same parameters and outputs)."""

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False):
        group, o = get_group(self.group), self.num_orientations
        (k_h, b_h), w_r, psi_q, head = symvin_params(self)
        x = planner_inputs(mazes, goal_maps, o, jnp.float32)
        invariant = sum(transform_grid(k_h, g, (0, 1)) for g in group.elements) / group.order
        stem = conv(x, invariant, b_h)
        r = conv(stem, w_r[None, None])  # [B,S,S,O] trivial
        r = jnp.repeat(r, group.order, axis=-1)  # as a regular field, constant in h
        v = jnp.zeros_like(r)
        vs = []
        for _ in range(self.k):
            q = group_conv(jnp.concatenate([r, v], axis=-1), psi_q, group)
            v = jnp.max(q.reshape(*q.shape[:3], -1, group.order), axis=-2)
            vs.append(v)
        q = group_conv(jnp.concatenate([r, v], axis=-1), psi_q, group)
        logits = _readout(self, q, head)
        if return_intermediates:
            return logits, {"v": jnp.stack(vs), "q": q}
        return logits


class ReferenceSymGPPN(_SymPlanBase):
    """:class:`jgppn.models.symplan.SymGPPN` (and, with ``group="trivial"``, ConvGPPN),
    plainly (same parameters and outputs)."""

    @nn.compact
    def __call__(self, mazes, goal_maps, return_intermediates: bool = False):
        group, o = get_group(self.group), self.num_orientations
        (k_h, b_h), psi_r, psi_q0, psi_g, head = gated_params(self)
        x = planner_inputs(mazes, goal_maps, o, jnp.float32)
        stem = lift_conv(x, k_h, group) + jnp.repeat(b_h, group.order)
        r = group_conv(stem, psi_r, group)
        h = c = group_conv(r, psi_q0, group)
        hs = []
        for _ in range(self.k):
            a = group_conv(jnp.concatenate([r, h], axis=-1), psi_g, group)
            h, c = lstm_cell(a, c)  # gate order (i, f, g, o)
            hs.append(h)
        logits = _readout(self, h, head)
        if return_intermediates:
            return logits, {"h": jnp.stack(hs)}
        return logits


class ReferenceConvGPPN(ReferenceSymGPPN):
    """:class:`jgppn.models.symplan.ConvGPPN`, plainly."""

    group: str = "trivial"
