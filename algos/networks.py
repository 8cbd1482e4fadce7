"""Agent networks for RLPD/DrQ (Flax linen): LayerNorm MLPs, the REDQ critic ensemble and a
tanh-Gaussian actor; image encoders are in `algos/encoders.py` and `algos/conv.py`.

Why: RLPD's stability comes from LayerNorm critics and a large ensemble (appendix B: REDQ with
10 members, FC(256, 256)); the ensemble is one `nn.vmap` over parameters so all members run
in one batched forward.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from algos.encoders import ObsEncoder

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
