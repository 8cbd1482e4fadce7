"""RLPD's state, its update (UTD critic steps, then one actor and one temperature step) and
`make_rlpd`, the factory that binds the static layout to these module-level functions."""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from algos import drq
from algos.rlpd import losses, networks
from algos.rlpd.config import LANE_FIELDS, RLPDConfig
from algos.rlpd.networks import RLPDNetworks, encode, redq_subset
from algos.validate import lane_scalars

# Adam at step size 1, scaled by the lane's learning rate after: the same optimiser state
# and, for a constant rate, the same numbers as optax.adam(rate)
ADAM = optax.adam(1.0)


@flax.struct.dataclass
class RLPDState:
    critic_params: dict  # {"obs_encoder": ..., "ensemble": ...}
    target_critic_params: dict
    actor_params: dict
    log_alpha: jax.Array
    critic_opt: optax.OptState
    actor_opt: optax.OptState
    temp_opt: optax.OptState
    step: jax.Array


class RLPD(NamedTuple):
    init: Callable
    update: Callable
    act: Callable
    losses: "Losses"
    values: Callable  # (state, obs, key) -> (action, log pi, Q of every critic, alpha)
    hparams: Callable  # (overrides=None) -> {LANE_FIELDS name: float32 array}
    actor_view: Callable  # state -> the parameters acting reads (what a robot actor gets)
    act_view: Callable  # (view, obs, key, deterministic) -> action, as `act`


class Losses(NamedTuple):
    critic: Callable
    actor: Callable
    temperature: Callable


class Static(NamedTuple):
    """What the update binds at construction: config, networks, observation spec and the
    lane scalars' resolver (`hp_of(hp)`: the lane's values, the config's by default)."""
    cfg: RLPDConfig
    nets: RLPDNetworks
    obs_spec: dict
    hp_of: Callable


def _scaled(updates, rate):
    return jax.tree.map(lambda u: u * rate, updates)


def init(st: Static, key, hp: dict | None = None) -> RLPDState:
    k1, k2 = jax.random.split(key)
    obs = {k: jnp.zeros((1,) + tuple(v.shape), v.dtype) for k, v in st.obs_spec.items()}
    cp = st.nets.critic.init(k1, obs, jnp.zeros((1, st.nets.action_size)))["params"]
    feats = encode(st.nets, cp, obs)
    ap = st.nets.actor.init(k2, feats)["params"]
    log_alpha = jnp.log(jnp.asarray(st.hp_of(hp)["init_temperature"], jnp.float32))
    # a copy, so donating the state never donates one buffer twice
    tp = jax.tree.map(jnp.copy, cp)
    return RLPDState(critic_params=cp, target_critic_params=tp, actor_params=ap,
                     log_alpha=log_alpha, critic_opt=ADAM.init(cp), actor_opt=ADAM.init(ap),
                     temp_opt=ADAM.init(log_alpha), step=jnp.zeros((), jnp.int32))


# named scopes only label the compiled program's instructions (profiles group by them)
def _augment(st: Static, key, batch):
    with jax.named_scope("drq_shift"):
        cams = st.nets.cameras
        return drq.augment_batch(key, batch, cams) if (st.cfg.augment and cams) else batch


def critic_step(st: Static, state: RLPDState, inp, hp):
    mb, key = inp
    h = st.hp_of(hp)
    k_aug, k_eps, k_sub = jax.random.split(key, 3)
    mb = _augment(st, k_aug, mb)
    eps = jax.random.normal(k_eps, (st.cfg.batch_size, st.nets.action_size))
    subset = redq_subset(k_sub, st.cfg.num_critics, st.cfg.num_min)
    grads, info = jax.grad(losses.critic_loss, argnums=3, has_aux=True)(
        st.nets, st.cfg.backup_entropy, h, state.critic_params, state.target_critic_params,
        state.actor_params, state.log_alpha, mb, eps, subset)
    with jax.named_scope("critic_adam"):
        upd, opt = ADAM.update(grads, state.critic_opt, state.critic_params)
        cp = optax.apply_updates(state.critic_params, _scaled(upd, h["critic_lr"]))
    with jax.named_scope("target_update"):
        tp = optax.incremental_update(cp, state.target_critic_params, h["tau"])
    return state.replace(critic_params=cp, target_critic_params=tp, critic_opt=opt), info


def update(st: Static, state: RLPDState, batch: dict, key: jax.Array, hp: dict | None = None):
    """UTD critic steps (a scan, one minibatch slice each), then one actor and one
    temperature step on the last slice. Batch leaves lead with `[utd, batch_size]`."""
    cfg, A, B = st.cfg, st.nets.action_size, st.cfg.batch_size
    h = st.hp_of(hp)
    lead = jax.tree.leaves(batch)[0].shape[:2]
    assert lead == (cfg.utd, B), \
        f"batch leaves must lead with (utd, batch)={(cfg.utd, B)}, got {lead}"
    assert batch["action"].shape[-1] == A, batch["action"].shape
    keys = jax.random.split(key, cfg.utd + 2)
    state, cinfo = jax.lax.scan(lambda s, x: critic_step(st, s, x, hp), state,
                                (batch, keys[: cfg.utd]))
    mb = _augment(st, keys[-2], jax.tree.map(lambda x: x[-1], batch))
    eps = jax.random.normal(keys[-1], (B, A))
    agrads, ainfo = jax.grad(losses.actor_loss, argnums=1, has_aux=True)(
        st.nets, state.actor_params, state.critic_params, state.log_alpha, mb["obs"], eps)
    with jax.named_scope("actor_adam"):
        upd, aopt = ADAM.update(agrads, state.actor_opt, state.actor_params)
        ap = optax.apply_updates(state.actor_params, _scaled(upd, h["actor_lr"]))
    tgrad, tinfo = jax.grad(losses.temperature_loss, argnums=1, has_aux=True)(
        h, state.log_alpha, ainfo["entropy"])
    upd, topt = ADAM.update(tgrad, state.temp_opt, state.log_alpha)
    log_alpha = optax.apply_updates(state.log_alpha, _scaled(upd, h["temp_lr"]))
    state = state.replace(actor_params=ap, actor_opt=aopt, log_alpha=log_alpha,
                          temp_opt=topt, step=state.step + 1)
    metrics = {**jax.tree.map(jnp.mean, cinfo), **ainfo, **tinfo}
    return state, metrics


def make_rlpd(config: RLPDConfig, obs_spec: dict, action_size: int) -> RLPD:
    """Bind the static layout; `obs_spec` maps names to objects with `.shape`/`.dtype`
    (unbatched). Returns RLPD(init, update, act, losses, values, hparams, actor_view,
    act_view)."""
    nets = networks.make_networks(config, obs_spec, action_size)
    target_entropy = (-action_size / 2.0 if config.target_entropy is None
                      else float(config.target_entropy))
    hp_of, hparams = lane_scalars(config, LANE_FIELDS, {"target_entropy": target_entropy})
    st = Static(config, nets, obs_spec, hp_of)

    def critic(cp, tp, ap, log_alpha, batch, next_eps, subset, hp=None):
        return losses.critic_loss(nets, config.backup_entropy, hp_of(hp), cp, tp, ap,
                                  log_alpha, batch, next_eps, subset)

    def temperature(log_alpha, entropy, hp=None):
        return losses.temperature_loss(hp_of(hp), log_alpha, entropy)

    return RLPD(functools.partial(init, st), functools.partial(update, st),
                functools.partial(networks.act, nets),
                Losses(critic, functools.partial(losses.actor_loss, nets), temperature),
                functools.partial(networks.values, nets), hparams, networks.actor_view,
                functools.partial(networks.act_view, nets))
