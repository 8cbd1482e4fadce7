"""Image encoders by name and the observation encoder the agents share: one encoder per
camera, concatenated with the proprioceptive entries. "conv" (`algos/conv.py`) and
"mobilenet" (MobileNetV3-Small, `algos/mobilenet.py`), so an agent never names an encoder
class; `check_encoder_kwargs` validates a config's encoder options before anything is traced.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import flax.linen as nn
import jax.numpy as jnp

from algos.conv import COMPUTE_DTYPES, CONV_IMPLS, ConvEncoder
from algos.mobilenet import MobileNetEncoder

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
