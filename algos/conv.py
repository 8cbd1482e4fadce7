"""The conv image encoder and the learned spatial embedding, in their own module so the
agent networks and MobileNet (which reuses the embedding) each import them, not each other.

Learned spatial embedding (the RLPD / DrQ "SpatialLearnedEmbeddings" variant, not a spatial
softmax): conv features `[H, W, C]` are reduced with a learned weight per (position, channel,
feature), `out[c, f] = sum_{h,w} x[h, w, c] * K[h, w, c, f]`, flattened to `C * F`. It keeps
where-information that global pooling throws away, with far fewer parameters than flattening.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class SpatialLearnedEmbeddings(nn.Module):
    """`[..., H, W, C]` -> `[..., C * num_features]` by a learned per-position weighting."""

    num_features: int = 8

    @nn.compact
    def __call__(self, x):
        h, w, c = x.shape[-3:]
        k = self.param("kernel", nn.initializers.lecun_normal(), (h, w, c, self.num_features))
        out = jnp.einsum("...hwc,hwcf->...cf", x, k)
        return out.reshape(out.shape[:-2] + (c * self.num_features,))


CONV_IMPLS = ("lax", "gemm")
COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


class Conv(nn.Module):
    """A VALID 2-D convolution with nn.Conv's parameters (`kernel` [kh, kw, C, F], `bias`)
    and two lowerings. "lax" is `lax.conv_general_dilated`. "gemm" gathers the kh*kw shifted
    views into patches and runs one matmul: under `vmap` over seeds (one kernel per seed) it
    becomes a batched GEMM, where the "lax" form turns into a grouped convolution.
    `dtype`: the compute dtype (parameters stay float32)."""

    features: int
    kernel_size: tuple[int, int] = (3, 3)
    strides: tuple[int, int] = (1, 1)
    impl: str = "lax"
    dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        kh, kw = self.kernel_size
        sh, sw = self.strides
        c = x.shape[-1]
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (kh, kw, c, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        dt = COMPUTE_DTYPES[self.dtype]
        lead = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:]).astype(dt)
        kernel = kernel.astype(dt)
        if self.impl == "lax":
            y = jax.lax.conv_general_dilated(x, kernel, (sh, sw), "VALID",
                                             dimension_numbers=("NHWC", "HWIO", "NHWC"))
        elif self.impl == "gemm":
            h, w = x.shape[1:3]
            ho, wo = (h - kh) // sh + 1, (w - kw) // sw + 1
            views = [x[:, i:i + sh * (ho - 1) + 1:sh, j:j + sw * (wo - 1) + 1:sw]
                     for i in range(kh) for j in range(kw)]
            y = jnp.concatenate(views, axis=-1) @ kernel.reshape(kh * kw * c, self.features)
        else:
            raise ValueError(f"Conv.impl={self.impl!r}: must be one of {CONV_IMPLS}")
        y = y + bias.astype(dt)
        return y.reshape(lead + y.shape[1:])


class ConvEncoder(nn.Module):
    """Small DrQ-style conv net for uint8 images -> latent (LayerNorm + tanh).
    `conv`, `dtype`: the convolutions' lowering and compute dtype (`Conv`)."""

    features: Sequence[int] = (32, 32, 32, 32)
    strides: Sequence[int] = (2, 1, 1, 1)
    num_spatial: int = 8
    latent: int = 50
    conv: str = "lax"
    dtype: str = "float32"

    @nn.compact
    def __call__(self, img):
        assert img.dtype == jnp.uint8 and img.shape[-1] == 3, (img.dtype, img.shape)
        return self.trunk(img.astype(jnp.float32) / 255.0)

    def trunk(self, x):
        """Float images in [0, 1] -> latent (the classifier's encoder calls this directly)."""
        for i, (f, s) in enumerate(zip(self.features, self.strides)):
            if min(x.shape[-3:-1]) < 3:
                raise ValueError(f"ConvEncoder strides={tuple(self.strides)}: conv layer {i} "
                                 f"gets a {x.shape[-3]}x{x.shape[-2]} map, smaller than its "
                                 "3x3 kernel; use smaller strides or larger images")
            x = nn.relu(Conv(f, (3, 3), (s, s), self.conv, self.dtype, name=f"Conv_{i}")(x))
        x = SpatialLearnedEmbeddings(self.num_spatial)(x.astype(jnp.float32))
        return jnp.tanh(nn.LayerNorm()(nn.Dense(self.latent)(x)))
