"""Networks for RLPD/DrQ (Flax linen): LayerNorm MLPs, the REDQ critic ensemble, a
tanh-Gaussian actor and per-camera image encoders.

Why: RLPD's stability comes from LayerNorm critics and a large ensemble (appendix B: REDQ with
10 members, FC(256, 256)); the ensemble is one `nn.vmap` over parameters so all members run
in one batched forward. Encoders are looked up by name (`ENCODERS`): "conv" (below) and
"mobilenet" (MobileNetV3-Small with optional local ImageNet weights, `algos/mobilenet.py`), so
the agent never names an encoder class.

Learned spatial embedding (the RLPD / DrQ "SpatialLearnedEmbeddings" variant, not a spatial
softmax): conv features `[H, W, C]` are reduced with a learned weight per (position, channel,
feature), `out[c, f] = sum_{h,w} x[h, w, c] * K[h, w, c, f]`, flattened to `C * F`. It keeps
where-information that global pooling throws away, with far fewer parameters than flattening.
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

# mobilenet imports SpatialLearnedEmbeddings from here lazily (at call time), so this
# top-level import is safe whichever of the two modules is imported first
from algos.mobilenet import MobileNetEncoder

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class MLP(nn.Module):
    """Dense -> [LayerNorm] -> relu per hidden layer."""

    hidden: Sequence[int]
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.Dense(h)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.relu(x)
        return x


class QHead(nn.Module):
    """One critic: Q(features, action) -> scalar."""

    hidden: Sequence[int]
    layer_norm: bool = True

    @nn.compact
    def __call__(self, features, action):
        x = jnp.concatenate([features, action], axis=-1)
        return nn.Dense(1)(MLP(self.hidden, self.layer_norm)(x))[..., 0]


ENSEMBLE_INPUTS = ("shared", "broadcast")


class Ensemble(nn.Module):
    """`num` independent QHeads, vmapped over params: -> `[num, ...batch]`.

    `input`: "shared" hands every member the same features (`in_axes=None`); "broadcast"
    copies them to each member first, so each layer is one matmul batched over members
    (same values and parameters; whether XLA lays it out better on a GPU is what
    `reboot bench update --ensemble-input` measures; on the CPU both run alike)."""

    hidden: Sequence[int]
    num: int = 10
    layer_norm: bool = True
    input: str = "shared"

    @nn.compact
    def __call__(self, features, action):
        shared = self.input == "shared"
        vm = nn.vmap(QHead, variable_axes={"params": 0}, split_rngs={"params": True},
                     in_axes=None if shared else 0, out_axes=0, axis_size=self.num)
        if not shared:
            features, action = (jnp.broadcast_to(x, (self.num,) + x.shape)
                                for x in (features, action))
        return vm(self.hidden, self.layer_norm)(features, action)


class TanhGaussianActor(nn.Module):
    """-> (mean, log_std) of the pre-tanh Gaussian; log_std clipped to [-20, 2]."""

    hidden: Sequence[int]
    action_size: int
    layer_norm: bool = False

    @nn.compact
    def __call__(self, features):
        x = MLP(self.hidden, self.layer_norm)(features)
        mean = nn.Dense(self.action_size)(x)
        log_std = nn.Dense(self.action_size)(x)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def tanh_gaussian_sample(mean, log_std, eps):
    """Reparameterised sample -> (action in (-1, 1), log-prob with the tanh correction).

    `eps` is standard normal noise of the action shape (drawn by the caller, so tests can
    reproduce it). log pi(a) = sum[log N(u; mean, std) - log(1 - tanh(u)^2)], with the
    stable form log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)).
    """
    std = jnp.exp(log_std)
    u = mean + std * eps
    logp_u = -0.5 * eps**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)
    correction = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(logp_u - correction, axis=-1)


# ----------------------------------------------------------------------------- encoders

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


def check_encoder_kwargs(cfg) -> None:
    """Validate an agent or classifier config's `encoder_kwargs` before anything is traced:
    a tuple of (name, value) pairs, and the conv encoder's `conv` / `dtype` entries (one
    line naming the value and the allowed ones)."""
    kwargs = cfg.encoder_kwargs
    if not (isinstance(kwargs, tuple) and all(isinstance(p, tuple) and len(p) == 2
                                              and isinstance(p[0], str) for p in kwargs)):
        raise ValueError(f"{type(cfg).__name__}.encoder_kwargs={kwargs!r}: must be a tuple "
                         "of (name, value) pairs")
    kw = dict(kwargs)
    for key in ("conv", "dtype"):
        if key in kw and cfg.encoder != "conv":
            raise ValueError(f"{type(cfg).__name__}.encoder_kwargs {key}={kw[key]!r}: allowed "
                             f"only with encoder='conv' (got {cfg.encoder!r})")
    for key, allowed in (("conv", CONV_IMPLS), ("dtype", tuple(COMPUTE_DTYPES))):
        if key in kw and kw[key] not in allowed:
            raise ValueError(f"{type(cfg).__name__}.encoder_kwargs {key}={kw[key]!r}: must be "
                             f"one of {allowed}")
    module = ENCODERS.get(cfg.encoder)
    if module is not None:
        import dataclasses
        allowed = sorted(f.name for f in dataclasses.fields(module)
                         if f.name not in ("parent", "name"))
        unknown = sorted(set(kw) - set(allowed))
        if unknown:
            raise ValueError(f"{type(cfg).__name__}.encoder_kwargs {unknown}: not options of "
                             f"encoder={cfg.encoder!r}; allowed {allowed}")
    if cfg.encoder != "conv":
        return
    layers = {}
    for key in ("features", "strides"):
        v = kw.get(key, getattr(ConvEncoder, key))
        if not (isinstance(v, tuple) and v and all(isinstance(x, int) and x >= 1 for x in v)):
            raise ValueError(f"{type(cfg).__name__}.encoder_kwargs {key}={v!r}: must be a "
                             "non-empty tuple of positive ints, one per conv layer")
        layers[key] = v
    if len(layers["features"]) != len(layers["strides"]):
        raise ValueError(f"{type(cfg).__name__}.encoder_kwargs features={layers['features']!r}"
                         f" and strides={layers['strides']!r}: must have one entry per layer "
                         "each (same length)")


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


ENCODERS: dict[str, Callable[..., nn.Module]] = {"conv": ConvEncoder,
                                                 "mobilenet": MobileNetEncoder}


def make_encoder(kind: str, **kwargs) -> nn.Module:
    """Encoder factory keyed by name (`ENCODERS`); kwargs go to the module."""
    if kind not in ENCODERS:
        raise ValueError(f"encoder must be one of {sorted(ENCODERS)}; got {kind!r}")
    return ENCODERS[kind](**kwargs)


def pixel_keys(obs_spec: dict) -> tuple[str, ...]:
    """Cameras are the uint8 `[H, W, 3]` entries of the observation spec (sorted)."""
    return tuple(sorted(k for k, v in obs_spec.items()
                        if v.dtype == jnp.uint8 and len(v.shape) == 3))


class ObsEncoder(nn.Module):
    """One encoder per camera, concatenated with the (flattened) proprioceptive entries."""

    cameras: tuple[str, ...]
    encoder: str = "conv"
    encoder_kwargs: tuple = ()  # ((name, value), ...): hashable for Flax

    @nn.compact
    def __call__(self, obs: dict):
        parts = [make_encoder(self.encoder, name=f"enc_{k}", **dict(self.encoder_kwargs))(obs[k])
                 for k in self.cameras]
        for k in sorted(obs):
            if k not in self.cameras:
                parts.append(jnp.asarray(obs[k], jnp.float32))
        return jnp.concatenate(parts, axis=-1)


class Critic(nn.Module):
    """Shared observation encoder + REDQ ensemble. `encode` is what the actor reuses."""

    cameras: tuple[str, ...]
    hidden: Sequence[int]
    num: int = 10
    layer_norm: bool = True
    encoder: str = "conv"
    encoder_kwargs: tuple = ()
    ensemble_input: str = "shared"

    def setup(self):
        self.obs_encoder = ObsEncoder(self.cameras, self.encoder, self.encoder_kwargs)
        self.ensemble = Ensemble(self.hidden, self.num, self.layer_norm, self.ensemble_input)

    def encode(self, obs):
        return self.obs_encoder(obs)

    def q(self, features, action):
        return self.ensemble(features, action)

    def __call__(self, obs, action):
        return self.ensemble(self.obs_encoder(obs), action)
