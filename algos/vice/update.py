"""The classifier's state and step (B goals against B replay observations) and `make_vice`,
the factory that binds the static layout to these module-level functions."""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from algos import drq
from algos.encoders import pixel_keys
from algos.validate import lane_scalars
from algos.vice.config import LANE_FIELDS, VICEConfig
from algos.vice.losses import (bce_with_logits, gradient_penalty, mixup, sample_mixup_lambda,
                               smooth_labels)
from algos.vice.networks import VICEClassifier

ADAM = optax.adam(1.0)  # scaled by the lane's rate after (= optax.adam(rate))


@flax.struct.dataclass
class VICEState:
    params: dict
    opt_state: optax.OptState
    step: jax.Array


class VICE(NamedTuple):
    init: Callable
    update: Callable
    reward: Callable
    logits: Callable
    hparams: Callable  # (overrides=None) -> {LANE_FIELDS name: float32 array}


class Static(NamedTuple):
    """What the classifier binds at construction: config, module, the cameras it reads and
    their image shapes, and the lane scalars' resolver."""
    cfg: VICEConfig
    clf: nn.Module
    cameras: tuple[str, ...]
    shapes: dict
    hp_of: Callable


def sample_goals(goals: dict, key: jax.Array, batch_size: int) -> dict:
    """Minibatch with replacement from a device-resident goal set {camera: [N, H, W, 3]};
    one index per sample shared by all cameras (their images are of the same moment)."""
    ns = {v.shape[0] for v in goals.values()}
    assert len(ns) == 1, f"goal cameras disagree on N: {ns}"
    idx = jax.random.randint(key, (batch_size,), 0, ns.pop())
    return {k: v[idx] for k, v in goals.items()}


def to_float(st: Static, obs: dict) -> dict:
    for c in st.cameras:
        assert obs[c].dtype == jnp.uint8 and obs[c].shape[-3:] == st.shapes[c], \
            (c, obs[c].dtype, obs[c].shape, st.shapes[c])
    return {c: obs[c].astype(jnp.float32) / 255.0 for c in st.cameras}


def init(st: Static, key) -> VICEState:
    x = {c: jnp.zeros((1,) + st.shapes[c], jnp.float32) for c in st.cameras}
    params = st.clf.init(key, x, train=False)["params"]
    return VICEState(params=params, opt_state=ADAM.init(params), step=jnp.zeros((), jnp.int32))


def logits(st: Static, state: VICEState, obs: dict) -> jax.Array:
    """Deterministic (dropout off, no augmentation) logits of a batched uint8 obs dict."""
    return st.clf.apply({"params": state.params}, to_float(st, obs), train=False)


def reward(st: Static, state: VICEState, obs: dict) -> jax.Array:
    """log p(goal | obs) = log_sigmoid(logit) <= 0: the RL reward."""
    return jax.nn.log_sigmoid(logits(st, state, obs))


def loss(st: Static, params, x, targets, dropout_key, hp=None):
    """bce(mixed, smoothed targets) + w * penalty, both on the one training forward pass
    (dropout on); grad_norm is reported as 0 when the penalty is off (a zero weight in
    the config, and none given per lane)."""
    def fn(inp):
        return st.clf.apply({"params": params}, inp, train=True, rngs={"dropout": dropout_key})
    if st.cfg.grad_penalty > 0 or "grad_penalty" in (hp or {}):
        out, gp, norms = gradient_penalty(fn, x)
    else:
        out, gp, norms = fn(x), jnp.zeros(()), jnp.zeros(())
    bce = bce_with_logits(out, targets)
    total = bce + st.hp_of(hp)["grad_penalty"] * gp
    return total, {"loss": total, "bce": bce, "grad_penalty": gp, "grad_norm": jnp.mean(norms)}


def update(st: Static, state: VICEState, goal_obs: dict, neg_obs: dict, key: jax.Array,
           hp: dict | None = None):
    """One classifier step on B goals (y = 1) + B replay observations (y = 0).

    Metrics: the training loss pieces, and accuracy / mean p(goal) of the state going in
    on the un-augmented, un-mixed batch with dropout off (what `reward` would say)."""
    cfg, cams, B = st.cfg, st.cameras, st.cfg.batch_size
    for c in cams:
        assert goal_obs[c].shape[0] == B and neg_obs[c].shape[0] == B, \
            (c, goal_obs[c].shape, neg_obs[c].shape, B)
    k_aug, k_lam, k_perm, k_drop = jax.random.split(key, 4)
    both = {c: jnp.concatenate([goal_obs[c], neg_obs[c]]) for c in cams}  # goals first
    det = logits(st, state, both)
    if cfg.augment:  # one call over all 2B: every sample gets its own shift anyway
        both = drq.augment_obs(k_aug, both, cams)
    x = to_float(st, both)
    y = jnp.concatenate([jnp.ones((B,)), jnp.zeros((B,))])
    if cfg.mixup_alpha > 0:
        x, y = mixup(sample_mixup_lambda(k_lam, cfg.mixup_alpha, 2 * B),
                     jax.random.permutation(k_perm, 2 * B), x, y)
    h = st.hp_of(hp)
    targets = smooth_labels(y, h["label_smoothing"])
    grads, info = jax.grad(loss, argnums=1, has_aux=True)(st, state.params, x, targets,
                                                          k_drop, hp)
    upd, opt = ADAM.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, jax.tree.map(lambda u: u * h["lr"], upd))
    p = jax.nn.sigmoid(det)
    correct = jnp.concatenate([det[:B] > 0, det[B:] <= 0])
    metrics = {**info, "accuracy": jnp.mean(correct.astype(jnp.float32)),
               "p_goal_pos": jnp.mean(p[:B]), "p_goal_neg": jnp.mean(p[B:])}
    return state.replace(params=params, opt_state=opt, step=state.step + 1), metrics


def make_vice(config: VICEConfig, obs_spec: dict) -> VICE:
    """Bind the static layout; `obs_spec` maps names to objects with `.shape`/`.dtype`
    (unbatched). Only camera entries are used."""
    cfg = config
    all_cams = pixel_keys(obs_spec)
    cams = all_cams if cfg.cameras is None else tuple(cfg.cameras)
    if not cams:
        raise ValueError("VICE needs at least one camera (uint8 HxWx3 entry) in obs_spec; "
                         f"got keys {sorted(obs_spec)}")
    missing = [c for c in cams if c not in all_cams]
    if missing:
        raise ValueError(f"VICEConfig.cameras={cfg.cameras!r}: {missing} are not cameras of "
                         f"obs_spec; must be a subset of {list(all_cams)}")
    shapes = {c: tuple(obs_spec[c].shape) for c in cams}
    clf = VICEClassifier(cams, tuple(cfg.hidden), cfg.feature_dropout, cfg.head_dropout,
                         cfg.encoder, tuple(cfg.encoder_kwargs))
    hp_of, hparams = lane_scalars(cfg, LANE_FIELDS)
    st = Static(cfg, clf, cams, shapes, hp_of)
    return VICE(functools.partial(init, st), functools.partial(update, st),
                functools.partial(reward, st), functools.partial(logits, st), hparams)
