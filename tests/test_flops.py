"""matmul_flops against FLOP counts worked out by hand."""

import jax
import jax.numpy as jnp
import pytest

from jgppn.analysis.flops import matmul_flops
from jgppn.models import PlannerConfig, make_planner


def spec(*shape):
    return jax.ShapeDtypeStruct(shape, jnp.float32)


def test_dot_and_batched_einsum():
    assert matmul_flops(jnp.dot, spec(7, 5), spec(5, 3)) == 2 * 7 * 5 * 3
    einsum = lambda a, b: jnp.einsum("bij,bjk->bik", a, b)  # noqa: E731
    assert matmul_flops(einsum, spec(4, 7, 5), spec(4, 5, 3)) == 2 * 4 * 7 * 5 * 3
    assert matmul_flops(jnp.add, spec(7, 5), spec(7, 5)) == 0  # elementwise costs nothing


def test_convolution():
    def conv(x, w):  # NCHW, OIHW, SAME padding: every output pixel costs a full kernel
        return jax.lax.conv_general_dilated(x, w, (1, 1), "SAME")

    assert matmul_flops(conv, spec(2, 3, 10, 12), spec(8, 3, 5, 5)) == (
        2 * (2 * 8 * 10 * 12) * (3 * 5 * 5))


def test_loops_multiply_by_trip_count_and_cond_takes_the_dearer_branch():
    def loop(x, w):
        x = jax.lax.fori_loop(0, 6, lambda i, x: jnp.tanh(x @ w), x)  # static: a scan
        return jax.lax.scan(lambda c, _: (c @ w, None), x, None, length=4)[0]

    assert matmul_flops(loop, spec(9, 5), spec(5, 5)) == 10 * 2 * 9 * 5 * 5

    def branch(p, x, w):
        return jax.lax.cond(p, lambda: (x @ w) @ w, lambda: x @ w)

    assert matmul_flops(branch, jax.ShapeDtypeStruct((), bool), spec(9, 5), spec(5, 5)) == (
        2 * 2 * 9 * 5 * 5)


def test_gradients_count_the_backward_matmuls():
    loss = lambda x, w: (x @ w).sum()  # noqa: E731
    # forward x@w, then dx = g w^T and dw = x^T g: three products of the same size
    assert matmul_flops(jax.grad(loss, argnums=(0, 1)), spec(9, 5), spec(5, 3)) == (
        3 * 2 * 9 * 5 * 3)


def test_custom_vjp_and_remat_are_followed():
    @jax.custom_vjp
    def product(x, w):
        return x @ w

    product.defvjp(lambda x, w: (x @ w, (x, w)), lambda res, g: (g @ res[1].T, res[0].T @ g))
    assert matmul_flops(product, spec(9, 5), spec(5, 3)) == 2 * 9 * 5 * 3
    grad = jax.grad(lambda x, w: product(x, w).sum(), argnums=(0, 1))
    assert matmul_flops(grad, spec(9, 5), spec(5, 3)) == 3 * 2 * 9 * 5 * 3
    assert matmul_flops(jax.checkpoint(product), spec(9, 5), spec(5, 3)) == 2 * 9 * 5 * 3


def test_while_loop_with_matmuls_is_refused():
    def loop(x, w):
        return jax.lax.while_loop(lambda x: x.sum() < 1e3, lambda x: x @ w, x)

    with pytest.raises(ValueError, match="while_loop does 450 matmul FLOPs"):
        matmul_flops(loop, spec(9, 5), spec(5, 5))


def test_gppn_step_is_one_recurrent_product():
    """GPPN on N mazes of S x S runs K-1 products h[N S^2, l_h] x [l_h, 4 l_h + F^2] (gates
    and the F x F taps; 681 columns for l_h 150, F 9, zero-padded to 704, a multiple of 32),
    plus a stem and a policy head smaller than one of them."""
    n, s, f, l_h = 2, 15, 9, 150
    maze, goal = jnp.ones((n, s, s)), jnp.zeros((n, 1, s, s))

    def forward_flops(k):
        model = make_planner(PlannerConfig(model="gppn", k=k, f=f, l_h=l_h))
        params = jax.eval_shape(model.init, jax.random.key(0), maze, goal)
        return matmul_flops(model.apply, params, maze, goal)

    product = 2 * n * s * s * l_h * 704
    assert forward_flops(7) - forward_flops(6) == product
    assert 5 * product < forward_flops(6) < 6 * product
