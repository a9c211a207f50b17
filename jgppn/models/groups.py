"""The symmetry groups of the square grid and their group convolutions, as plain array maps.

The planners of :mod:`jgppn.models.symplan` (SymVIN, SymGPPN; Zhao et al., ICLR 2023) are built
from convolutions that commute with the rotations and mirrorings of the grid. This module
holds the groups and the layers, written as ordinary convolutions with structured kernels
(no steerable basis): every layer here is a filter bank that :func:`jgppn.models.common.conv2d`
or ``lax.conv`` applies in one call.

**Groups.** ``"c4"``: the four quarter-turns; ``"d4"``: the four quarter-turns and their
mirror images (order 8); ``"trivial"``: the identity alone (a plain CNN, used by ConvGPPN).
An element is ``g = (m, r)``, m ∈ {0, 1}, r ∈ Z_4, acting on an image as "mirror left-right
if m = 1, then rotate r quarter-turns counter-clockwise on screen" (``numpy.rot90``'s sense
on (row, column)); its index on the group axis is ``4·m + r``. Product
``(m1, r1)·(m2, r2) = (m1 xor m2, r1 + (−1)^m1 · r2 mod 4)``.

**Fields.** A *trivial* field is one channel per feature, ``f'(x) = f(g⁻¹x)``. A *regular*
field has |G| channels per feature, channel ``c·|G| + idx(h)`` (field-major), and
``(L_g f)(x, h) = f(g⁻¹x, g⁻¹h)``: output slice h is the spatially transformed input slice
g⁻¹h (:func:`transform_regular`).

**Layers** (ψ a free filter; T_h the spatial transform of element h; ⋆ cross-correlation with
zero "same" padding, odd F, so a filter turns about its centre pixel):

- lifting, trivial → regular (:func:`lift_bank`): output slice h = input ⋆ T_h ψ;
- group convolution, regular → regular (:func:`group_bank`): output slice h reads input slice
  k through T_h ψ[h⁻¹k];
- invariant, trivial → trivial (:func:`invariant_kernel`): ψ averaged over the group, so
  T_g ψ = ψ;
- max over fields (:func:`field_max`): V(x, h) = max_c Q(x, c, h), which keeps the group axis;
- the equivariant action head (:func:`action_pooling`): a group convolution to one regular
  field per orbit of actions, read out at the group elements that carry an orbit's base action
  to each action.

For zero padding on a square map these layers are exactly equivariant about the map centre,
for any side. Actions permute under the group as their moves do
(:func:`action_permutation`); the tests derive the same permutations from the exact
planner's optimal actions on transformed mazes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import jax
import jax.numpy as jnp
import numpy as np

from jgppn.worlds.mechanisms import Mechanism

Array = jax.Array

GROUPS = ("c4", "d4")  # the groups a symmetric planner accepts (PlannerConfig.group)


@dataclass(frozen=True)
class Group:
    """A subgroup of D4 acting on the square grid: ``"trivial"``, ``"c4"`` or ``"d4"``.

    ``elements`` lists (m, r) in group-axis order; ``product[i, j]`` is the index of
    ``elements[i]·elements[j]``, ``inverse[i]`` that of ``elements[i]⁻¹`` (numpy, static).
    """

    name: str

    def __post_init__(self):
        if self.name not in ("trivial", *GROUPS):
            raise ValueError(f"unknown group {self.name!r}; expected one of {GROUPS} "
                             f"(or 'trivial')")

    @cached_property
    def elements(self) -> tuple[tuple[int, int], ...]:
        rotations = 1 if self.name == "trivial" else 4
        mirrors = 2 if self.name == "d4" else 1
        return tuple((m, r) for m in range(mirrors) for r in range(rotations))

    @property
    def order(self) -> int:
        """|G|, the number of elements (channels per regular field)."""
        return len(self.elements)

    def index(self, element: tuple[int, int]) -> int:
        return self.elements.index((element[0], element[1] % 4))

    @cached_property
    def product(self) -> np.ndarray:
        """[|G|, |G|] int: index of elements[i]·elements[j]."""
        table = np.zeros((self.order, self.order), np.int32)
        for i, (m1, r1) in enumerate(self.elements):
            for j, (m2, r2) in enumerate(self.elements):
                table[i, j] = self.index((m1 ^ m2, r1 + (-1) ** m1 * r2))
        return table

    @cached_property
    def inverse(self) -> np.ndarray:
        """[|G|] int: index of each element's inverse."""
        return np.array([int(np.flatnonzero(row == 0)[0]) for row in self.product], np.int32)


def get_group(name: str) -> Group:
    """The :class:`Group` called ``name``; a ValueError naming it if there is none."""
    return Group(name)


def transform_grid(x: Array, element: tuple[int, int], axes: tuple[int, int] = (1, 2)) -> Array:
    """T_g on the two spatial ``axes`` (rows, columns) of x: mirror left-right if m, then
    ``r`` counter-clockwise quarter-turns. Any array, shape kept (square spatial axes)."""
    m, r = element
    if m:
        x = jnp.flip(x, axis=axes[1])
    return jnp.rot90(x, k=r % 4, axes=axes)


def transform_regular(f: Array, element: tuple[int, int], group: Group,
                      axes: tuple[int, int] = (1, 2)) -> Array:
    """L_g of regular fields f [..., C·|G|] (channel-last, field-major):
    ``(L_g f)(x, h) = f(g⁻¹x, g⁻¹h)``."""
    n = group.order
    g_inv = group.inverse[group.index(element)]
    source = group.product[g_inv]  # g⁻¹h for every h
    fields = f.reshape(*f.shape[:-1], -1, n)[..., source]
    return transform_grid(fields.reshape(f.shape), element, axes)


def lift_bank(psi: Array, group: Group) -> Array:
    """Lifting filter bank, trivial → regular: ψ [F,F,Ci,Co] -> [F,F,Ci,Co·|G|], output
    channel ``c·|G| + h`` = T_h ψ[..., c]."""
    bank = jnp.stack([transform_grid(psi, g, (0, 1)) for g in group.elements], axis=-1)
    return bank.reshape(*psi.shape[:3], -1)


def group_bank(psi: Array, group: Group) -> Array:
    """Group-convolution filter bank, regular → regular: ψ [F,F,Ci,|G|,Co] ->
    [F,F,Ci·|G|,Co·|G|], whose block (input slice k, output slice h) is T_h ψ[:, :, :, h⁻¹k]."""
    f1, f2, ci, n, co = psi.shape
    if n != group.order:
        raise ValueError(f"group filter has {n} group slices, group {group.name!r} has "
                         f"{group.order} elements")
    banks = []
    for h_index, h in enumerate(group.elements):
        source = group.product[group.inverse[h_index]]  # h⁻¹k for every k
        banks.append(transform_grid(psi[:, :, :, source, :], h, (0, 1)))
    bank = jnp.stack(banks, axis=-1)  # [F,F,Ci,|G|(k),Co,|G|(h)]
    return bank.reshape(f1, f2, ci * n, co * n)


def invariant_kernel(psi: Array, group: Group) -> Array:
    """An invariant trivial → trivial filter: ψ [F,F,Ci,Co] averaged over T_g, g ∈ G."""
    return sum(transform_grid(psi, g, (0, 1)) for g in group.elements) / group.order


def regular_bias(bias: Array, group: Group) -> Array:
    """One bias per regular field [C] -> its channels [C·|G|] (constant on the group axis, the
    only equivariant bias)."""
    return jnp.repeat(bias, group.order)


def field_max(q: Array, group: Group) -> Array:
    """V(x, h) = max_c Q(x, c, h): [..., C·|G|] -> [..., |G|], the max over the field
    multiplicity keeping the group axis.

    Read at the first maximal field (argmax), so the gradient goes to one field, as PyTorch's
    max and :func:`jgppn.models.reference.value_max`.
    """
    q = q.reshape(*q.shape[:-1], -1, group.order)
    best = jnp.argmax(q, axis=-2)[..., None, :]
    return jnp.take_along_axis(q, best, axis=-2)[..., 0, :]


def _move_image(dy: int, dx: int, element: tuple[int, int]) -> tuple[int, int]:
    """The move (dy, dx) (rows down, columns right) as T_g carries it."""
    m, r = element
    if m:
        dx = -dx
    for _ in range(r % 4):  # a counter-clockwise quarter-turn on screen: N -> W, E -> N
        dy, dx = -dx, dy
    return dy, dx


def action_permutation(mechanism: Mechanism, group: Group) -> np.ndarray:
    """[|G|, A] int: ``perm[g, a]`` is the action that T_g makes of action a (a maze turned by
    g has, at T_g x, the optimal action perm[g, a] where the original had a at x).

    Read off the mechanism's moves; a ValueError for a mechanism the group does not act on
    (one with several orientations, or whose moves are not closed under the group).
    """
    if mechanism.num_orientations != 1:
        raise ValueError(f"mechanism {mechanism.name!r} has {mechanism.num_orientations} "
                         f"orientations: the grid symmetries act on position-only mechanisms "
                         f"(news, moore), not on a heading")
    moves = [(row[0][0], row[0][1]) for row in mechanism.moves]
    perm = np.zeros((group.order, len(moves)), np.int32)
    for gi, g in enumerate(group.elements):
        for a, (dy, dx) in enumerate(moves):
            image = _move_image(dy, dx, g)
            if image not in moves:
                raise ValueError(f"mechanism {mechanism.name!r}: move {(dy, dx)} becomes "
                                 f"{image} under {g}, which is not a move")
            perm[gi, a] = moves.index(image)
    return perm


def action_orbits(mechanism: Mechanism, group: Group) -> tuple[int, ...]:
    """The base action of each orbit of the group on the actions, in action order (NEWS: one
    orbit, (0,) = N; Moore under C4/D4: the axis moves and the diagonals, (0, 4))."""
    perm = action_permutation(mechanism, group)
    seen, bases = set(), []
    for a in range(perm.shape[1]):
        if a not in seen:
            bases.append(a)
            seen.update(int(b) for b in perm[:, a])
    return tuple(bases)


def action_pooling(mechanism: Mechanism, group: Group) -> np.ndarray:
    """[n_orbits·|G|, A] float32: the readout of the equivariant head.

    The head is a 1×1 group convolution to one regular field z_o per action orbit o (channel
    ``o·|G| + h``); the logit of action a in orbit o is the mean of z_o(x, h) over the
    elements h that carry the orbit's base action a₀ to a: ``logit(x, a) = mean_{h·a₀ = a}
    z_o(x, h)``. Under g, z_o(x, h) becomes z_o(g⁻¹x, g⁻¹h), so the logits become
    logit(g⁻¹x, g⁻¹a): the action channels permute exactly as the optimal actions do.
    """
    perm = action_permutation(mechanism, group)
    bases = action_orbits(mechanism, group)
    pool = np.zeros((len(bases) * group.order, perm.shape[1]), np.float32)
    for o, base in enumerate(bases):
        for h in range(group.order):
            pool[o * group.order + h, perm[h, base]] = 1.0
    return pool / pool.sum(axis=0, keepdims=True)
