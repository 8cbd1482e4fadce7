"""RLPD's networks and what reads them: the critic (shared observation encoder + REDQ
ensemble), the tanh-Gaussian actor, and pure functions of (networks, parameters) that the
losses, the update and the policy share (Brax's networks / losses / training split)."""

from __future__ import annotations

from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from algos.encoders import pixel_keys
from algos.networks import Critic, Ensemble, TanhGaussianActor, tanh_gaussian_sample
from algos.rlpd.config import RLPDConfig


class RLPDNetworks(NamedTuple):
    """The static layout: Flax modules (hashable, no parameters) and the camera names."""
    critic: nn.Module
    actor: nn.Module
    subset_ensemble: nn.Module  # an ensemble of num_min members: the REDQ target's critics
    cameras: tuple[str, ...]
    action_size: int


def make_networks(cfg: RLPDConfig, obs_spec: dict, action_size: int) -> RLPDNetworks:
    if action_size < 1:
        raise ValueError(f"action_size must be >= 1; got {action_size}")
    cams = pixel_keys(obs_spec)
    critic = Critic(cams, tuple(cfg.hidden), cfg.num_critics, cfg.critic_layer_norm,
                    cfg.encoder, tuple(cfg.encoder_kwargs), cfg.ensemble_input)
    actor = TanhGaussianActor(tuple(cfg.hidden), action_size, cfg.actor_layer_norm)
    # the target needs only the M drawn critics: gather their parameters and run an
    # ensemble of M (a fifth of the target forward at N=10, M=2), same values as all N
    # followed by a selection
    subset = Ensemble(tuple(cfg.hidden), cfg.num_min, cfg.critic_layer_norm, cfg.ensemble_input)
    return RLPDNetworks(critic, actor, subset, cams, action_size)


def encode(nets: RLPDNetworks, params, obs):
    return nets.critic.apply({"params": params}, obs, method=Critic.encode)


def q(nets: RLPDNetworks, params, feats, action):
    return nets.critic.apply({"params": params}, feats, action, method=Critic.q)


def q_subset(nets: RLPDNetworks, params, feats, action, subset):
    members = jax.tree.map(lambda x: x[subset], params["ensemble"])
    return nets.subset_ensemble.apply({"params": members}, feats, action)


def policy(nets: RLPDNetworks, actor_params, feats, eps):
    mean, log_std = nets.actor.apply({"params": actor_params}, feats)
    return tanh_gaussian_sample(mean, log_std, eps)


def redq_subset(key: jax.Array, num: int, k: int) -> jax.Array:
    """`k` distinct critic indices out of `num` (without replacement)."""
    return jax.random.choice(key, num, (k,), replace=False)


def actor_view(state) -> dict:
    """The parameters acting reads (the critic's observation encoder and the actor), all a
    robot's actor needs: the learner sends these, not the critics or optimisers."""
    enc = state.critic_params.get("obs_encoder")
    return {"actor": state.actor_params, **({"obs_encoder": enc} if enc is not None else {})}


def act_view(nets: RLPDNetworks, view: dict, obs: dict, key: jax.Array,
             deterministic=False):
    """`act` from an `actor_view`; `deterministic` may be a traced bool (one program for
    both, as the robot's exported actor is)."""
    enc = {"obs_encoder": view["obs_encoder"]} if "obs_encoder" in view else {}
    feats = nets.critic.apply({"params": enc}, obs, method=Critic.encode)
    mean, log_std = nets.actor.apply({"params": view["actor"]}, feats)
    if isinstance(deterministic, bool) and deterministic:
        return jnp.tanh(mean)
    sample = tanh_gaussian_sample(mean, log_std, jax.random.normal(key, mean.shape))[0]
    return sample if isinstance(deterministic, bool) else jnp.where(deterministic,
                                                                    jnp.tanh(mean), sample)


def act(nets: RLPDNetworks, state, obs: dict, key: jax.Array, deterministic: bool = False):
    """Batched obs (leaves `[n, ...]`) -> actions `[n, A]` in [-1, 1]."""
    return act_view(nets, actor_view(state), obs, key, deterministic)


def values(nets: RLPDNetworks, state, obs: dict, key: jax.Array):
    """-> (a ~ pi(.|s) `[n, A]`, log pi(a|s) `[n]`, Q_i(s, a) of every critic `[N, n]`,
    alpha): what a soft Monte-Carlo return of the same policy is compared against
    (`harness.checks.value`)."""
    feats = encode(nets, state.critic_params, obs)
    mean, log_std = nets.actor.apply({"params": state.actor_params}, feats)
    a, logp = tanh_gaussian_sample(mean, log_std, jax.random.normal(key, mean.shape))
    return a, logp, q(nets, state.critic_params, feats, a), jnp.exp(state.log_alpha)
