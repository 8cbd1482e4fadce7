"""The classifier loss's pieces (eq. 2): label smoothing, mixup, binary cross-entropy and
the WGAN-GP gradient penalty, each a pure function."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import optax

_NORM_EPS = 1e-12  # inside the sqrt of the gradient norm: d sqrt(s)/ds is inf at s = 0


def smooth_labels(y: jax.Array, alpha: float) -> jax.Array:
    """Binary label smoothing, two classes: y (1 - alpha) + alpha / 2 (0.2: 1 -> 0.9, 0 -> 0.1)."""
    return y * (1.0 - alpha) + 0.5 * alpha


def mixup(lam: jax.Array, perm: jax.Array, x: dict, y: jax.Array):
    """Blend sample i with sample perm[i] by lam[i]: inputs (every camera) and labels alike.

    x leaves `[n, ...]` float, y and lam `[n]`, perm a permutation of `range(n)`."""
    def blend(a):
        w = lam.reshape(lam.shape + (1,) * (a.ndim - 1))
        return w * a + (1.0 - w) * a[perm]
    return {k: blend(v) for k, v in x.items()}, blend(y)


def sample_mixup_lambda(key: jax.Array, alpha: float, n: int) -> jax.Array:
    """lam ~ Beta(alpha, alpha), one per sample. Beta(1, 1) is exactly U(0, 1): drawn as a
    uniform then, which skips the gamma sampler's rejection loop (cheaper to compile/run)."""
    if alpha == 1.0:
        return jax.random.uniform(key, (n,))
    return jax.random.beta(key, alpha, alpha, (n,))


def bce_with_logits(logits: jax.Array, targets: jax.Array) -> jax.Array:
    """mean of -[t log sigmoid(z) + (1 - t) log sigmoid(-z)] (soft targets allowed)."""
    return jnp.mean(optax.sigmoid_binary_cross_entropy(logits, targets))


def gradient_penalty(fn: Callable, x: dict):
    """WGAN-GP term of eq. 2 for a per-sample scalar function `fn(x) -> [n]`.

    -> (fn(x), mean_i (||grad_{x_i} fn(x)_i||_2 - 1)^2, norms [n]); the norm runs over every
    leaf of sample i. One backward pass of sum_i fn(x)_i gives all per-sample gradients, which
    holds because samples do not interact in the forward pass (no batch statistics)."""
    def total(inp):
        out = fn(inp)
        return jnp.sum(out), out
    grads, out = jax.grad(total, has_aux=True)(x)
    sq = sum(jnp.sum(g.reshape(g.shape[0], -1) ** 2, axis=-1) for g in jax.tree.leaves(grads))
    norms = jnp.sqrt(sq + _NORM_EPS)
    return out, jnp.mean((norms - 1.0) ** 2), norms
