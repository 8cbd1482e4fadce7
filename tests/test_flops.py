"""`harness.bench.flops.count` against hand-counted multiply-adds."""

import jax
import jax.numpy as jnp
import pytest

from harness.bench import flops


def test_matmul_and_batched_matmul():
    a, b = jnp.ones((8, 16)), jnp.ones((16, 4))
    assert flops.count(lambda a, b: a @ b, a, b)["flops"] == 2 * 8 * 16 * 4
    x, y = jnp.ones((3, 5, 7)), jnp.ones((3, 7, 2))
    assert flops.count(lambda x, y: jnp.einsum("bij,bjk->bik", x, y), x, y)["flops"] == \
        2 * 3 * 5 * 7 * 2


def test_scan_body_counts_once_per_trip_and_cond_counts_its_dearest_branch():
    x, w = jnp.ones((8, 16)), jnp.ones((16, 16))

    def scanned(x, w):
        return jax.lax.scan(lambda c, _: (c @ w, None), x, None, length=5)[0]

    assert flops.count(scanned, x, w)["flops"] == 5 * 2 * 8 * 16 * 16

    def branchy(p, x, w):
        return jax.lax.cond(p, lambda: (x @ w) @ w, lambda: x @ w)

    assert flops.count(branchy, True, x, w)["flops"] == 2 * 2 * 8 * 16 * 16


def test_while_body_is_counted_once_and_reported():
    x, w = jnp.ones((4, 4)), jnp.ones((4, 4))
    out = flops.count(lambda x: jax.lax.while_loop(lambda c: c[0] < 3,
                                                   lambda c: (c[0] + 1, c[1] @ w),
                                                   (0, x))[1], x)
    assert out == {"flops": 2 * 4 * 4 * 4, "while_loops": 1}


@pytest.mark.parametrize("stride,groups", [(1, 1), (2, 1), (1, 2)])
def test_convolution_forward_and_both_gradients(stride, groups):
    n, h, c, f, k = 2, 9, 4, 6, 3
    x, w = jnp.ones((n, h, h, c)), jnp.ones((k, k, c // groups, f))

    def conv(x, w):
        return jax.lax.conv_general_dilated(x, w, (stride, stride), "VALID",
                                            dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                            feature_group_count=groups)

    ho = (h - k) // stride + 1
    fwd = 2 * n * ho * ho * f * k * k * (c // groups)
    assert flops.count(conv, x, w)["flops"] == fwd
    # the weight gradient sums the same products over (batch, output positions): equal
    # work; with the forward pass it doubles the count
    gw = flops.count(jax.grad(lambda w: conv(x, w).sum()), w)["flops"]
    assert gw == 2 * fwd
    if stride == 1:  # the input gradient of an unstrided conv is another dense conv
        gx = flops.count(jax.grad(lambda x: conv(x, w).sum()), x)["flops"]
        assert gx == fwd + 2 * n * h * h * c * k * k * (f // groups)
