"""The VICE classifier's networks: float-input encoder towers (mixup blends float images;
the agent's encoders take uint8) and the classifier head of appendix B."""

from __future__ import annotations

from typing import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from algos import mobilenet as mn
from algos.conv import ConvEncoder, SpatialLearnedEmbeddings


class FloatConvEncoder(ConvEncoder):
    """ConvEncoder's layers for float images in [0, 1] (mixup blends pixels, not bytes):
    the same fields and parameter tree."""

    @nn.compact
    def __call__(self, x):
        assert jnp.issubdtype(x.dtype, jnp.floating) and x.shape[-1] == 3, (x.dtype, x.shape)
        return self.trunk(x)


class FloatMobileNetEncoder(mn.MobileNetEncoder):
    """`mobilenet.MobileNetEncoder` for float images in [0, 1]: the same fields (weights,
    freeze, num_spatial, latent), parameter tree and weight loading; only the input contract
    differs (the backbone `MobileNetV3Small` itself accepts floats)."""

    @nn.compact
    def __call__(self, x):
        assert jnp.issubdtype(x.dtype, jnp.floating) and x.shape[-1] == 3, (x.dtype, x.shape)

        def init_fn(key):
            if self.weights is None or not self.is_initializing():
                return mn.init_backbone(key)
            return mn.init_with_weights(mn.backbone_shapes(), self.weights)

        feats = mn.MobileNetV3Small().apply({"params": self.param(mn.BACKBONE, init_fn)}, x)
        if self.freeze:
            feats = jax.lax.stop_gradient(feats)
        feats = SpatialLearnedEmbeddings(self.num_spatial)(feats)
        return jnp.tanh(nn.LayerNorm()(nn.Dense(self.latent)(feats)))


# the classifier's float-input counterparts of `encoders.ENCODERS`, under the same names
VICE_ENCODERS: dict[str, Callable[..., nn.Module]] = {"conv": FloatConvEncoder,
                                                      "mobilenet": FloatMobileNetEncoder}


class VICEClassifier(nn.Module):
    """{camera: float [..., H, W, 3] in [0, 1]} -> goal logit [...]."""

    cameras: tuple[str, ...]
    hidden: tuple[int, ...] = (256, 256)
    feature_dropout: float = 0.5
    head_dropout: float = 0.1
    encoder: str = "conv"
    encoder_kwargs: tuple = ()

    @nn.compact
    def __call__(self, images: dict, train: bool = False):
        enc = VICE_ENCODERS[self.encoder]
        x = jnp.concatenate([enc(name=f"enc_{k}", **dict(self.encoder_kwargs))(images[k])
                             for k in self.cameras], axis=-1)
        x = nn.Dropout(self.feature_dropout, deterministic=not train)(x)
        for h in self.hidden:
            x = nn.leaky_relu(nn.Dense(h)(x))
        x = nn.Dropout(self.head_dropout, deterministic=not train)(x)
        return nn.Dense(1)(x)[..., 0]
