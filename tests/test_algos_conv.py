"""`conv.Conv`: the "gemm" lowering (patches + one matmul, what vmapped seeds want) and
the bfloat16 compute dtype against Flax's own nn.Conv, and the encoder's config checks."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from algos.conv import Conv, ConvEncoder
from algos.rlpd import RLPDConfig
from algos.vice import VICEConfig


@pytest.mark.parametrize("strides", [(1, 1), (2, 2), (2, 1)])
@pytest.mark.parametrize("impl", ["lax", "gemm"])
def test_conv_matches_flax_conv(strides, impl):
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 3, 17, 16, 5))  # two leading dims
    ref = nn.Conv(7, (3, 3), strides=strides, padding="VALID")
    params = ref.init(jax.random.PRNGKey(1), x)
    want = ref.apply(params, x)
    got = Conv(7, (3, 3), strides, impl).apply(params, x)  # the same parameter tree
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_vmapped_seeds_give_each_seed_its_own_kernel():
    x = jax.random.normal(jax.random.PRNGKey(0), (4, 12, 12, 3))
    conv = Conv(6, (3, 3), (1, 1), "gemm")
    params = jax.vmap(lambda k: conv.init(k, x))(jax.random.split(jax.random.PRNGKey(1), 3))
    out = jax.vmap(lambda p: conv.apply(p, x))(params)
    for s in range(3):
        one = jax.tree.map(lambda a: a[s], params)
        np.testing.assert_allclose(out[s], Conv(6, (3, 3), (1, 1), "lax").apply(one, x),
                                   rtol=1e-5, atol=1e-5)


def test_encoder_variants_share_parameters_and_agree():
    img = jax.random.randint(jax.random.PRNGKey(0), (3, 64, 64, 3), 0, 256).astype(jnp.uint8)
    params = ConvEncoder().init(jax.random.PRNGKey(1), img)
    assert sorted(params["params"]) == ["Conv_0", "Conv_1", "Conv_2", "Conv_3", "Dense_0",
                                        "LayerNorm_0", "SpatialLearnedEmbeddings_0"]
    base = ConvEncoder().apply(params, img)
    np.testing.assert_allclose(ConvEncoder(conv="gemm").apply(params, img), base, atol=1e-5)
    bf16 = ConvEncoder(conv="gemm", dtype="bfloat16").apply(params, img)
    assert bf16.dtype == jnp.float32
    # bfloat16 keeps 8 bits of mantissa: the tanh latent moves by about 1e-2, not more
    err = float(jnp.abs(bf16 - base).max())
    assert 0 < err < 0.05, err


@pytest.mark.parametrize("cfg_cls", [RLPDConfig, VICEConfig])
def test_bad_encoder_kwargs_are_refused_before_tracing(cfg_cls):
    with pytest.raises(ValueError, match=r"encoder_kwargs conv='fft': must be one of \('lax', "
                                         r"'gemm'\)"):
        cfg_cls(encoder_kwargs=(("conv", "fft"),))
    with pytest.raises(ValueError, match="encoder_kwargs dtype='float16'"):
        cfg_cls(encoder_kwargs=(("dtype", "float16"),))
    with pytest.raises(ValueError, match="conv='gemm': allowed only with encoder='conv'"):
        cfg_cls(encoder="mobilenet", encoder_kwargs=(("conv", "gemm"),))
    with pytest.raises(ValueError, match=r"encoder_kwargs strides=\(2, 0\): must be a "
                                         "non-empty tuple of positive ints"):
        cfg_cls(encoder_kwargs=(("features", (8, 8)), ("strides", (2, 0))))
    with pytest.raises(ValueError, match=r"features=\(32, 32, 32, 32\) and strides=\(2, 2\): "
                                         "must have one entry per layer"):
        cfg_cls(encoder_kwargs=(("strides", (2, 2)),))


def test_encoder_strides_shrink_the_map_and_too_small_a_map_is_named():
    img = jnp.zeros((1, 64, 64, 3), jnp.uint8)
    enc = ConvEncoder(strides=(2, 2, 2, 2))
    params = enc.init(jax.random.PRNGKey(0), img)
    # 64 -> 31 -> 15 -> 7 -> 3 (VALID 3x3): the spatial embedding's kernel is [3, 3, C, F]
    assert params["params"]["SpatialLearnedEmbeddings_0"]["kernel"].shape[:2] == (3, 3)
    assert enc.apply(params, img).shape == (1, 50)
    with pytest.raises(ValueError, match=r"strides=\(2, 2, 2, 2\): conv layer 3 gets a 1x1 "
                                         "map, smaller than its 3x3 kernel"):
        enc.init(jax.random.PRNGKey(0), jnp.zeros((1, 16, 16, 3), jnp.uint8))  # 7, 3, 1
