"""RLPD (Ball et al. 2023) as used by REBOOT: SAC + REDQ target + LayerNorm critics + high UTD.

Why each piece (paper section 4, appendix B):
  * REDQ target: min over 2 of 10 target critics drawn *without* replacement each critic step,
    which curbs overestimation at high UTD;
  * LayerNorm critics keep Q-values bounded when extrapolating off the prior data;
  * UTD: `utd` critic updates (a `lax.scan`, each on its own minibatch slice), a soft target
    update (tau) after every one, then one actor and one temperature update on the last
    slice; target entropy -|A|/2; entropy bonus in the backup.
With cameras, DrQ applies: shifts on obs/next_obs, the critic trains the shared encoder, the
actor reads its features through stop-gradient.

`make_rlpd(config, obs_spec, action_size) -> RLPD(init, update, act, losses, values,
hparams)`, all pure: init(key, hp=None) -> RLPDState;  update(state, batch, key, hp=None) ->
(state, metrics), batch leaves `[utd, batch_size, ...]`;  act(state, obs, key,
deterministic=False) -> action;  values(state, obs, key) -> the sampled action, its log-prob
and every critic's Q of it.

Configs that differ only in the scalars of `LANE_FIELDS` (learning rates, discount, tau,
initial temperature, target entropy) give the same shapes and the same program: `hp`, a
dict of those fields (`hparams(overrides)` builds and validates one), is an array argument,
so `jax.vmap(update)` over stacked `hp`s runs such configs side by side, one lane each.
Without `hp` the config's values are compile-time constants, as before.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from algos import drq
from algos.networks import (ENCODERS, ENSEMBLE_INPUTS, Critic, Ensemble, TanhGaussianActor,
                            check_encoder_kwargs, pixel_keys, tanh_gaussian_sample)
from algos.validate import checker, lane_scalars


@dataclasses.dataclass(frozen=True)
class RLPDConfig:
    """Appendix B defaults. Validated on construction (ValueError names field and range)."""

    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    temp_lr: float = 3e-4
    discount: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    utd: int = 4
    num_critics: int = 10
    num_min: int = 2
    hidden: tuple[int, ...] = (256, 256)
    critic_layer_norm: bool = True
    actor_layer_norm: bool = False
    init_temperature: float = 1.0
    target_entropy: float | None = None  # None -> -|A| / 2
    backup_entropy: bool = True
    encoder: str = "conv"
    encoder_kwargs: tuple = ()  # ((name, value), ...) for the encoder factory
    augment: bool = True  # DrQ shifts when there are cameras
    # how the critic ensemble gets its input (networks.Ensemble): the same values either way
    ensemble_input: str = "shared"

    def __post_init__(self):
        need = checker(self)
        for f in ("actor_lr", "critic_lr", "temp_lr"):
            need(0.0 < getattr(self, f) < 1.0, f, "in (0, 1)")
        need(0.0 <= self.discount < 1.0, "discount", "in [0, 1)")
        need(0.0 < self.tau <= 1.0, "tau", "in (0, 1]")
        need(isinstance(self.batch_size, int) and self.batch_size >= 1, "batch_size",
             "an int >= 1")
        need(isinstance(self.utd, int) and self.utd >= 1, "utd", "an int >= 1")
        need(isinstance(self.num_critics, int) and self.num_critics >= 1, "num_critics",
             "an int >= 1")
        need(isinstance(self.num_min, int) and 1 <= self.num_min <= self.num_critics,
             "num_min", f"an int in [1, num_critics={self.num_critics}]")
        need(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden),
             "hidden", "a non-empty tuple of ints >= 1")
        need(self.init_temperature > 0.0, "init_temperature", "> 0")
        need(self.encoder in ENCODERS, "encoder", f"one of {sorted(ENCODERS)}")
        need(self.ensemble_input in ENSEMBLE_INPUTS, "ensemble_input",
             f"one of {ENSEMBLE_INPUTS}")
        check_encoder_kwargs(self)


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


class Losses(NamedTuple):
    critic: Callable
    actor: Callable
    temperature: Callable


# RLPDConfig fields that are plain scalars in the update: no shape depends on them
LANE_FIELDS = ("actor_lr", "critic_lr", "temp_lr", "discount", "tau", "init_temperature",
               "target_entropy")


def redq_subset(key: jax.Array, num: int, k: int) -> jax.Array:
    """`k` distinct critic indices out of `num` (without replacement)."""
    return jax.random.choice(key, num, (k,), replace=False)


def make_rlpd(config: RLPDConfig, obs_spec: dict, action_size: int) -> RLPD:
    """Bind the static layout; `obs_spec` maps names to objects with `.shape`/`.dtype`
    (unbatched). Returns RLPD(init, update, act, losses, values, hparams)."""
    cfg = config
    if action_size < 1:
        raise ValueError(f"action_size must be >= 1; got {action_size}")
    cams = pixel_keys(obs_spec)
    critic = Critic(cams, tuple(cfg.hidden), cfg.num_critics, cfg.critic_layer_norm,
                    cfg.encoder, tuple(cfg.encoder_kwargs), cfg.ensemble_input)
    actor = TanhGaussianActor(tuple(cfg.hidden), action_size, cfg.actor_layer_norm)
    target_entropy = (-action_size / 2.0 if cfg.target_entropy is None
                      else float(cfg.target_entropy))
    # Adam at step size 1, scaled by the lane's learning rate after: the same optimiser
    # state and, for a constant rate, the same numbers as optax.adam(rate)
    critic_tx = actor_tx = temp_tx = optax.adam(1.0)
    N, M, A, B = cfg.num_critics, cfg.num_min, action_size, cfg.batch_size
    hp_of, hparams = lane_scalars(cfg, LANE_FIELDS, {"target_entropy": target_entropy})

    def scaled(updates, rate):
        return jax.tree.map(lambda u: u * rate, updates)

    def encode(params, obs):
        return critic.apply({"params": params}, obs, method=Critic.encode)

    def q(params, feats, action):
        return critic.apply({"params": params}, feats, action, method=Critic.q)

    # the target needs only the M drawn critics: gather their parameters and run an
    # ensemble of M (a fifth of the target forward at N=10, M=2), same values as all N
    # followed by a selection
    subset_ensemble = Ensemble(tuple(cfg.hidden), M, cfg.critic_layer_norm, cfg.ensemble_input)

    def q_subset(params, feats, action, subset):
        members = jax.tree.map(lambda x: x[subset], params["ensemble"])
        return subset_ensemble.apply({"params": members}, feats, action)

    def policy(actor_params, feats, eps):
        mean, log_std = actor.apply({"params": actor_params}, feats)
        return tanh_gaussian_sample(mean, log_std, eps)

    def init(key, hp: dict | None = None) -> RLPDState:
        k1, k2 = jax.random.split(key)
        obs = {k: jnp.zeros((1,) + tuple(v.shape), v.dtype) for k, v in obs_spec.items()}
        cp = critic.init(k1, obs, jnp.zeros((1, A)))["params"]
        feats = encode(cp, obs)
        ap = actor.init(k2, feats)["params"]
        log_alpha = jnp.log(jnp.asarray(hp_of(hp)["init_temperature"], jnp.float32))
        # a copy, so donating the state never donates one buffer twice
        tp = jax.tree.map(jnp.copy, cp)
        return RLPDState(critic_params=cp, target_critic_params=tp, actor_params=ap,
                         log_alpha=log_alpha, critic_opt=critic_tx.init(cp),
                         actor_opt=actor_tx.init(ap), temp_opt=temp_tx.init(log_alpha),
                         step=jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------ losses (pure)
    def critic_loss(cp, tp, ap, log_alpha, batch, next_eps, subset, hp=None):
        """mean_{i,b} (Q_i(s,a) - y)^2, y = r + gamma m (min_{j in subset} Q'_j(s',a')
        - alpha log pi(a'|s')), a' = tanh(mu + sigma eps) from the current actor.

        Rows flagged `batch["absorbing"]` (optional, 0/1; terminal, m = 0) lead to a state
        the episode never leaves: y = r + gamma (r - alpha log pi(a'|s')) / (1 - gamma), its
        reward r (the reward of reaching s') and the entropy bonus there at every later
        step, the soft value of a self-loop (DAC's absorbing states). `hp`: the lane's
        scalars (gamma), the config's by default."""
        gamma = hp_of(hp)["discount"]
        next_feats = jax.lax.stop_gradient(encode(cp, batch["next_obs"]))
        next_a, next_logp = policy(ap, next_feats, next_eps)
        next_qs = q_subset(tp, encode(tp, batch["next_obs"]), next_a, subset)  # [M, B]
        next_q = jnp.min(next_qs, axis=0)
        bonus = -jnp.exp(log_alpha) * next_logp if cfg.backup_entropy else 0.0
        y = batch["reward"] + gamma * batch["discount_mask"] * (next_q + bonus)
        if "absorbing" in batch:
            stay = (batch["reward"] + bonus) / (1.0 - gamma)
            y = y + gamma * batch["absorbing"] * stay
        y = jax.lax.stop_gradient(y)
        qs = q(cp, encode(cp, batch["obs"]), batch["action"])
        loss = jnp.mean((qs - y[None]) ** 2)
        return loss, {"critic_loss": loss, "q": jnp.mean(qs), "target_q": jnp.mean(y)}

    def actor_loss(ap, cp, log_alpha, obs, eps):
        """mean_b (alpha log pi(a|s) - mean_i Q_i(s, a)); encoder features stop-gradient."""
        feats = jax.lax.stop_gradient(encode(cp, obs))
        a, logp = policy(ap, feats, eps)
        qv = jnp.mean(q(cp, feats, a), axis=0)
        loss = jnp.mean(jnp.exp(log_alpha) * logp - qv)
        return loss, {"actor_loss": loss, "entropy": -jnp.mean(logp)}

    def temperature_loss(log_alpha, entropy, hp=None):
        """alpha * (H - H_target): alpha grows when entropy falls below the target."""
        loss = jnp.exp(log_alpha) * (entropy - hp_of(hp)["target_entropy"])
        return loss, {"temperature_loss": loss, "alpha": jnp.exp(log_alpha)}

    # ------------------------------------------------------------------ update
    # named scopes only label the compiled program's instructions (profiles group by them)
    def augment(key, batch):
        with jax.named_scope("drq_shift"):
            return drq.augment_batch(key, batch, cams) if (cfg.augment and cams) else batch

    def critic_step(state: RLPDState, inp, hp):
        mb, key = inp
        h = hp_of(hp)
        k_aug, k_eps, k_sub = jax.random.split(key, 3)
        mb = augment(k_aug, mb)
        eps = jax.random.normal(k_eps, (B, A))
        subset = redq_subset(k_sub, N, M)
        grads, info = jax.grad(critic_loss, has_aux=True)(
            state.critic_params, state.target_critic_params, state.actor_params,
            state.log_alpha, mb, eps, subset, hp)
        with jax.named_scope("critic_adam"):
            upd, opt = critic_tx.update(grads, state.critic_opt, state.critic_params)
            cp = optax.apply_updates(state.critic_params, scaled(upd, h["critic_lr"]))
        with jax.named_scope("target_update"):
            tp = optax.incremental_update(cp, state.target_critic_params, h["tau"])
        return state.replace(critic_params=cp, target_critic_params=tp, critic_opt=opt), info

    def update(state: RLPDState, batch: dict, key: jax.Array, hp: dict | None = None):
        h = hp_of(hp)
        lead = jax.tree.leaves(batch)[0].shape[:2]
        assert lead == (cfg.utd, B), \
            f"batch leaves must lead with (utd, batch)={(cfg.utd, B)}, got {lead}"
        assert batch["action"].shape[-1] == A, batch["action"].shape
        keys = jax.random.split(key, cfg.utd + 2)
        state, cinfo = jax.lax.scan(lambda s, x: critic_step(s, x, hp), state,
                                    (batch, keys[: cfg.utd]))
        mb = augment(keys[-2], jax.tree.map(lambda x: x[-1], batch))
        eps = jax.random.normal(keys[-1], (B, A))
        agrads, ainfo = jax.grad(actor_loss, has_aux=True)(
            state.actor_params, state.critic_params, state.log_alpha, mb["obs"], eps)
        with jax.named_scope("actor_adam"):
            upd, aopt = actor_tx.update(agrads, state.actor_opt, state.actor_params)
            ap = optax.apply_updates(state.actor_params, scaled(upd, h["actor_lr"]))
        tgrad, tinfo = jax.grad(temperature_loss, has_aux=True)(state.log_alpha,
                                                                ainfo["entropy"], hp)
        upd, topt = temp_tx.update(tgrad, state.temp_opt, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, scaled(upd, h["temp_lr"]))
        state = state.replace(actor_params=ap, actor_opt=aopt, log_alpha=log_alpha,
                              temp_opt=topt, step=state.step + 1)
        metrics = {**jax.tree.map(jnp.mean, cinfo), **ainfo, **tinfo}
        return state, metrics

    def act(state: RLPDState, obs: dict, key: jax.Array, deterministic: bool = False):
        """Batched obs (leaves `[n, ...]`) -> actions `[n, A]` in [-1, 1]."""
        feats = encode(state.critic_params, obs)
        mean, log_std = actor.apply({"params": state.actor_params}, feats)
        if deterministic:
            return jnp.tanh(mean)
        return tanh_gaussian_sample(mean, log_std, jax.random.normal(key, mean.shape))[0]

    def values(state: RLPDState, obs: dict, key: jax.Array):
        """-> (a ~ pi(.|s) `[n, A]`, log pi(a|s) `[n]`, Q_i(s, a) of every critic `[N, n]`,
        alpha): what a soft Monte-Carlo return of the same policy is compared against
        (`harness.checks.value`)."""
        feats = encode(state.critic_params, obs)
        mean, log_std = actor.apply({"params": state.actor_params}, feats)
        a, logp = tanh_gaussian_sample(mean, log_std, jax.random.normal(key, mean.shape))
        return a, logp, q(state.critic_params, feats, a), jnp.exp(state.log_alpha)

    return RLPD(init, update, act, Losses(critic_loss, actor_loss, temperature_loss), values,
                hparams)
