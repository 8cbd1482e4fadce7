"""RLPD's three losses as pure functions of (networks, parameters, minibatch, noise) and the
lane's scalars `h` (a dict of `LANE_FIELDS` values: Python constants or traced arrays)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from algos.rlpd.networks import RLPDNetworks, encode, policy, q, q_subset


def critic_loss(nets: RLPDNetworks, backup_entropy: bool, h: dict, cp, tp, ap, log_alpha,
                batch, next_eps, subset):
    """mean_{i,b} (Q_i(s,a) - y)^2, y = r + gamma m (min_{j in subset} Q'_j(s',a')
    - alpha log pi(a'|s')), a' = tanh(mu + sigma eps) from the current actor.

    Rows flagged `batch["absorbing"]` (optional, 0/1; terminal, m = 0) lead to a state
    the episode never leaves: y = r + gamma (r - alpha log pi(a'|s')) / (1 - gamma), its
    reward r (the reward of reaching s') and the entropy bonus there at every later
    step, the soft value of a self-loop (DAC's absorbing states)."""
    gamma = h["discount"]
    next_feats = jax.lax.stop_gradient(encode(nets, cp, batch["next_obs"]))
    next_a, next_logp = policy(nets, ap, next_feats, next_eps)
    next_qs = q_subset(nets, tp, encode(nets, tp, batch["next_obs"]), next_a, subset)  # [M, B]
    next_q = jnp.min(next_qs, axis=0)
    bonus = -jnp.exp(log_alpha) * next_logp if backup_entropy else 0.0
    y = batch["reward"] + gamma * batch["discount_mask"] * (next_q + bonus)
    if "absorbing" in batch:
        stay = (batch["reward"] + bonus) / (1.0 - gamma)
        y = y + gamma * batch["absorbing"] * stay
    y = jax.lax.stop_gradient(y)
    qs = q(nets, cp, encode(nets, cp, batch["obs"]), batch["action"])
    loss = jnp.mean((qs - y[None]) ** 2)
    return loss, {"critic_loss": loss, "q": jnp.mean(qs), "target_q": jnp.mean(y)}


def actor_loss(nets: RLPDNetworks, ap, cp, log_alpha, obs, eps):
    """mean_b (alpha log pi(a|s) - mean_i Q_i(s, a)); encoder features stop-gradient."""
    feats = jax.lax.stop_gradient(encode(nets, cp, obs))
    a, logp = policy(nets, ap, feats, eps)
    qv = jnp.mean(q(nets, cp, feats, a), axis=0)
    loss = jnp.mean(jnp.exp(log_alpha) * logp - qv)
    return loss, {"actor_loss": loss, "entropy": -jnp.mean(logp)}


def temperature_loss(h: dict, log_alpha, entropy):
    """alpha * (H - H_target): alpha grows when entropy falls below the target."""
    loss = jnp.exp(log_alpha) * (entropy - h["target_entropy"])
    return loss, {"temperature_loss": loss, "alpha": jnp.exp(log_alpha)}
