"""Shared model pieces: PyTorch-default initialisers, NHWC convolutions, patch helpers.

Layout conventions (all planners): activations are NHWC ``[B, S, S, C]``, convolution kernels
HWIO ``[F, F, C_in, C_out]``, dense kernels ``[C_in, C_out]``. Convolutions are stride 1 with
zero "same" padding and odd F (cross-correlation, as in PyTorch).
"""

from __future__ import annotations

import functools
import math

import flax.linen as nn
import jax
import jax.numpy as jnp

Array = jax.Array

_COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def compute_dtype(name: str):
    """The jnp dtype of a config's ``dtype`` string ("float32" or "bfloat16")."""
    return _COMPUTE_DTYPES[name]


def uniform_init(bound: float):
    """Initialiser drawing U(-bound, bound), as float32 parameters."""

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


def torch_init(fan_in: int):
    """PyTorch's default Conv2d/Linear init for weights and biases: U(±1/√fan_in).

    (kaiming_uniform with a=√5 has bound gain·√(3/fan_in) = √(1/3)·√(3/fan_in) = 1/√fan_in.)
    """
    return uniform_init(1.0 / math.sqrt(fan_in))


def conv2d(x: Array, kernel: Array) -> Array:
    """Stride-1, zero-"same"-padded cross-correlation: [B,S,S,Ci] * [F,F,Ci,Co] -> [B,S,S,Co].

    Computed as patches @ kernel (im2col, see :func:`extract_patches`), accumulating in float32
    and returning float32. Not ``lax.conv``: XLA:CPU runs a convolution's kernel gradient inside
    a loop (the training loop's ``lax.scan`` over batches) as a naive convolution, far slower
    than outside one (experiments/bench/PERFORMANCE.md), while dots run at full speed everywhere.
    """
    f, _, cin, cout = kernel.shape
    if f == 1:
        return dense(x, kernel[0, 0])
    return dense(extract_patches(x, f), kernel.reshape(f * f * cin, cout))


def conv2d_lax(x: Array, kernel: Array) -> Array:
    """:func:`conv2d` by ``lax.conv_general_dilated``: the recurrent convolutions of the
    planners' ``impl="conv"`` form, and the reference the tests compare :func:`conv2d` with."""
    return jax.lax.conv_general_dilated(
        x, kernel, window_strides=(1, 1), padding="SAME",
        dimension_numbers=("NHWC", "HWIO", "NHWC"), preferred_element_type=jnp.float32)


def conv2d_pair(x: Array, k1: Array, b1: Array, k2: Array, dtype) -> Array:
    """``conv2d(conv2d(x, k1) + b1, k2)`` with no nonlinearity between: [B,S,S,Ci] -> [B,S,S,Co].

    k1 [F1,F1,Ci,C], b1 [C], k2 [F2,F2,C,Co]; computed in ``dtype``, returned float32. When the
    first conv's patches (plus a ones channel for b1) are narrower than C, the pair runs as
    one conv of those patches: the middle map is zero off the grid, and so is every patch
    feature, so ``conv2d(phi, k1' ∘ k2)`` with ``phi = [patches(x), 1]`` is the same sum,
    borders included. GPPN's stem (3x3 2->150, then 3x3 150->300) becomes a [N,171]x[171,300]
    dot instead of a [N,1350]x[1350,300] one, and its backward pass needs no gradient of the
    150-channel map.
    """
    f1, _, ci, c = k1.shape
    width = f1 * f1 * ci + 1
    if width >= c:
        y = conv2d(x.astype(dtype), k1.astype(dtype)) + b1
        return conv2d(y.astype(dtype), k2.astype(dtype))
    x = x.astype(dtype)
    phi = jnp.concatenate([extract_patches(x, f1), jnp.ones(x.shape[:3] + (1,), dtype)], axis=-1)
    w1 = jnp.concatenate([k1.reshape(width - 1, c), b1[None]], axis=0)  # [width, C]
    composed = jnp.einsum("jc,uvco->uvjo", w1, k2)  # float32: [F2,F2,width,Co]
    return conv2d(phi, composed.astype(dtype))


def dense(x: Array, kernel: Array) -> Array:
    """Channel matmul (a 1×1 conv): [..., Ci] @ [Ci, Co] -> [..., Co], float32 accumulation."""
    return jnp.dot(x, kernel, preferred_element_type=jnp.float32)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def extract_patches(x: Array, f: int) -> Array:
    """F×F zero-padded neighbourhoods: [B,S,S,C] -> [B,S,S,F·F·C].

    Patch index ``(u·F + v)·C + c`` holds ``x[b, i+u-F//2, j+v-F//2, c]`` (zero off the grid),
    the same (u, v, c) order as a HWIO kernel reshaped to ``[F·F·C, C_out]``, so
    ``extract_patches(x, F) @ K.reshape(-1, C_out)`` is the "same" conv of x with K.
    """
    p, s1, s2 = f // 2, x.shape[1], x.shape[2]
    xp = jnp.pad(x, ((0, 0), (p, p), (p, p), (0, 0)))
    return jnp.concatenate([xp[:, u:u + s1, v:v + s2, :] for u in range(f) for v in range(f)],
                           axis=-1)


def fold_patches(g: Array, f: int) -> Array:
    """Transpose of :func:`extract_patches`: [B,S,S,F·F·C] -> [B,S,S,C].

    ``out[b,m,n,c] = Σ_{u,v} g[b, m-u+F//2, n-v+F//2, (u·F+v)·C + c]`` (zero off the grid).
    """
    p, s1, s2 = f // 2, g.shape[1], g.shape[2]
    c = g.shape[-1] // (f * f)
    gp = jnp.pad(g, ((0, 0), (p, p), (p, p), (0, 0)))
    out = None
    for u in range(f):
        for v in range(f):
            k = (u * f + v) * c
            term = gp[:, 2 * p - u:2 * p - u + s1, 2 * p - v:2 * p - v + s2, k:k + c]
            out = term if out is None else out + term
    return out


def _extract_patches_fwd(x, f):
    return extract_patches(x, f), None


def _extract_patches_bwd(f, _, g):
    # Written out explicitly: autodiff's transpose of the slices (a sum of F·F pads of the
    # whole patch array) fuses into a loop that is F·F times too long on CPU.
    return (fold_patches(g, f),)


extract_patches.defvjp(_extract_patches_fwd, _extract_patches_bwd)


@jax.custom_vjp
def shift_sum(y: Array) -> Array:
    """Sum of per-offset maps: [B,S,S,F·F] -> [B,S,S,1] (F = √channels, odd).

    ``out[b,i,j] = Σ_{u,v} y[b, i+u-F//2, j+v-F//2, u·F+v]`` (zero off the grid). With
    ``y = h @ K.reshape(F·F, C).T`` this equals the one-output-channel conv of ``h`` with the
    HWIO kernel ``K [F,F,C,1]``, but the heavy part becomes a matmul that can share a dot with
    other projections of ``h``.
    """
    f = _taps_side(y.shape[-1])
    p = f // 2
    s1, s2 = y.shape[1], y.shape[2]
    yp = jnp.pad(y, ((0, 0), (p, p), (p, p), (0, 0)))
    out = yp[:, 0:s1, 0:s2, 0]
    for idx in range(1, f * f):
        u, v = divmod(idx, f)
        out = out + yp[:, u:u + s1, v:v + s2, idx]
    return out[..., None]


def _taps_side(taps: int) -> int:
    f = math.isqrt(taps)
    if f * f != taps or f % 2 == 0:
        raise ValueError(f"shift_sum needs F·F channels with F odd, got {taps}")
    return f


def _shift_sum_fwd(y):
    return shift_sum(y), y.shape


def shift_scatter(g: Array, f: int) -> Array:
    """Transpose of :func:`shift_sum`: [B,S,S,1] -> [B,S,S,F·F].

    ``out[b, m, n, u·F+v] = g[b, m-u+F//2, n-v+F//2]`` (zero off the grid): F·F shifted copies.
    """
    p, s1, s2 = f // 2, g.shape[1], g.shape[2]
    gp = jnp.pad(g[..., 0], ((0, 0), (p, p), (p, p)))
    taps = [gp[:, 2 * p - u:2 * p - u + s1, 2 * p - v:2 * p - v + s2]
            for u in range(f) for v in range(f)]
    return jnp.stack(taps, axis=-1)


def _shift_sum_bwd(shape, g):
    # Written out explicitly; autodiff's transpose (a sum of F·F pads) fuses badly on CPU.
    return (shift_scatter(g, _taps_side(shape[-1])),)


shift_sum.defvjp(_shift_sum_fwd, _shift_sum_bwd)


class Conv(nn.Module):
    """A PyTorch-initialised stride-1 "same" conv in NHWC (kernel HWIO, U(±1/√fan_in)).

    ``__call__`` computes in ``dtype`` and returns float32; :meth:`weights` exposes the raw
    parameters for callers that fuse several convolutions into one op.
    """

    features: int
    kernel_size: int
    in_features: int
    use_bias: bool = True
    dtype: jnp.dtype = jnp.float32

    def setup(self):
        f, cin = self.kernel_size, self.in_features
        init = torch_init(cin * f * f)
        self.kernel = self.param("kernel", init, (f, f, cin, self.features))
        if self.use_bias:
            self.bias = self.param("bias", init, (self.features,))

    def weights(self) -> tuple[Array, Array | None]:
        """The float32 (kernel [F,F,Ci,Co], bias [Co] or None)."""
        return self.kernel, self.bias if self.use_bias else None

    def __call__(self, x: Array) -> Array:
        x = x.astype(self.dtype)
        if self.kernel_size == 1:
            y = dense(x, self.kernel[0, 0].astype(self.dtype))
        else:
            y = conv2d(x, self.kernel.astype(self.dtype))
        if self.use_bias:
            y = y + self.bias
        return y


class PlannerBase(nn.Module):
    """The fields every planner module declares (the optimised and the reference ones).

    ``num_actions`` A and ``num_orientations`` O (the mechanism's), ``k`` K iterations, ``f``
    the odd size F of the recurrent kernel, ``l_h`` hidden channels and ``dtype`` the compute
    dtype (parameters stay float32); see :class:`~jgppn.models.config.PlannerConfig`. Each
    planner redeclares ``f`` where its default differs (a redeclared field keeps its place in
    the field order) and adds its own fields after these, so positional construction is
    ``Model(A, O, K, F, l_h, dtype, ...)``.
    """

    num_actions: int
    num_orientations: int
    k: int = 20
    f: int = 9
    l_h: int = 150
    dtype: jnp.dtype = jnp.float32


class OptimisedPlannerBase(PlannerBase):
    """:class:`PlannerBase` plus the speed and memory settings of the optimised planners (same
    outputs for every value): ``unroll``, the K-step ``lax.scan``'s unroll factor, and
    ``remat``, the recurrence's checkpointing (see :mod:`jgppn.models.remat`)."""

    unroll: int = 1
    remat: int = 0


def planner_inputs(mazes: Array, goal_maps: Array, num_orientations: int, dtype) -> Array:
    """Check shapes and build X = concat(maze, goal map): [B,S,S], [B,O,S,S] -> [B,S,S,O+1]."""
    if mazes.ndim != 3 or mazes.shape[1] != mazes.shape[2]:
        raise ValueError(f"mazes must be [B, S, S], got shape {mazes.shape}")
    b, s, _ = mazes.shape
    if goal_maps.shape != (b, num_orientations, s, s):
        raise ValueError(f"goal_maps must be [B, O, S, S] = {(b, num_orientations, s, s)}, "
                         f"got shape {goal_maps.shape}")
    x = jnp.concatenate([mazes[:, None].astype(dtype), goal_maps.astype(dtype)], axis=1)
    return jnp.transpose(x, (0, 2, 3, 1))


def reward_stem(mazes: Array, goal_maps: Array, num_orientations: int, l_h: int,
                dtype) -> tuple[Array, Array]:
    """VIN's, Hyper-VIN's and DT-VIN's stem, inside the calling module (parameters ``h`` and
    ``r``): X = concat(maze, goal map) [B,S,S,O+1] and the reward map
    R̄ = Conv1×1(Conv3×3(X) + b) [B,S,S,O] float32, no nonlinearity between the two convs
    (run as one :func:`conv2d_pair`)."""
    o = num_orientations
    x = planner_inputs(mazes, goal_maps, o, dtype)
    k_h, b_h = Conv(l_h, 3, o + 1, name="h").weights()
    k_r, _ = Conv(o, 1, l_h, use_bias=False, name="r").weights()
    return x, conv2d_pair(x, k_h, b_h, k_r, dtype)


def to_logits(y: Array, num_actions: int, num_orientations: int) -> Array:
    """[B,S,S,A·O] (channel a·O + o) -> float32 logits [B,A,O,S,S]."""
    b, s1, s2, _ = y.shape
    y = y.reshape(b, s1, s2, num_actions, num_orientations)
    return jnp.transpose(y, (0, 3, 4, 1, 2)).astype(jnp.float32)
