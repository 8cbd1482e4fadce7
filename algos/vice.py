"""VICE success classifier (Singh et al. 2019) as REBOOT uses it: the learned reward for RL.

Why (paper section 4, eq. 2; appendix B): a task is given by goal images only. A classifier
D_theta is trained with goal images as positives (y = 1) and replay observations as negatives
(y = 0); the reward is log p_theta(goal | o) = log_sigmoid(logit). Because the negatives come
from the policy's own data the classifier is adversarial, and strong regularisation keeps it
stable and its reward smooth:

  * mixup (alpha = 1): the 2B images (B goals + B replay) are paired with a random permutation
    of the same batch and blended, x = lam x_i + (1 - lam) x_j, lam ~ Beta(1, 1) drawn per
    sample; the label is blended by the same lam. Eq. 2 writes the loss as
    lam BCE(D(x), y_i) + (1 - lam) BCE(D(x), y_j); BCE is affine in its target, so that is
    exactly BCE(D(x), lam y_i + (1 - lam) y_j), which is what we compute.
  * label smoothing (0.2), the standard (optax / Szegedy et al.) definition with the binary
    label as two classes: y_s = y (1 - a) + a / 2, so 1 -> 0.9 and 0 -> 0.1. It is affine with
    weights summing to one, so smoothing before or after mixup gives the same target.
  * gradient penalty (weight 10), the WGAN-GP form that eq. 2 writes and ref. [60] defines:
    10 * mean_i (||d logit_i / d x_i||_2 - 1)^2, taken at the mixed-up inputs (mixup of a goal
    with a replay image is precisely WGAN-GP's interpolate), on the logit, over all cameras of
    a sample jointly, with x the float image in [0, 1]. Not the zero-centred ||grad||^2 form:
    the paper's equation has the "- 1".
  * DrQ random shifts on the uint8 images before mixup (`augment`), as for the critic.

Inputs are images only: goal images are photos of the object placed in the hand, so they
have no matching proprioception (joint readings of a hand that never executed the task), and
a classifier that saw proprioception could separate goals from replay by it alone. Non-camera
keys of an observation (e.g. "state") are ignored.

Head (appendix B: "Learned Spatial Embedding Dropout(0.5) FC(256, 256) -> LeakyReLU() ->
Dropout(0.1) FC(1)"): we read FC(256, 256) as the appendix uses it for the actor and critic,
two hidden layers of width 256 (as `RLPDConfig.hidden`), each followed by LeakyReLU (slope
0.01, the PyTorch default the notation implies): features -> Dropout(0.5) -> Dense(256) ->
LeakyReLU -> Dense(256) -> LeakyReLU -> Dropout(0.1) -> Dense(1). `hidden` is configurable.

Encoder: mixup blends float images, but `conv.ConvEncoder` takes uint8 only (it divides
by 255 itself). Rather than loosen that contract, the classifier has its own tower
`FloatConvEncoder`, the same layers and parameter tree as ConvEncoder but taking float images
in [0, 1] (so FloatConvEncoder(x / 255) == ConvEncoder(x) for the same parameters; tested).
Likewise `FloatMobileNetEncoder` for "mobilenet" (the paper's classifier backbone). Encoders
are looked up by the same names as `encoders.ENCODERS`, in `VICE_ENCODERS`.

`make_vice(config, obs_spec) -> VICE(init, update, reward, logits, hparams)`, all pure and
vmappable: init(key) -> VICEState;  update(state, goal_obs, neg_obs, key, hp=None) ->
(state, metrics);  reward(state, obs) -> [n] log p(goal | obs);  logits(state, obs) -> [n].
As in `algos.rlpd`, `hp` (a dict of `LANE_FIELDS`, built by `hparams`) makes those scalars
array inputs, so classifiers of configs that differ only in them vmap as lanes.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from algos import drq
from algos import mobilenet as mn
from algos.conv import ConvEncoder, SpatialLearnedEmbeddings
from algos.encoders import check_encoder_kwargs, pixel_keys
from algos.validate import checker, lane_scalars

_NORM_EPS = 1e-12  # inside the sqrt of the gradient norm: d sqrt(s)/ds is inf at s = 0
# VICEConfig fields that are plain scalars in the update (mixup's alpha and the dropout
# rates pick code paths, so they are not among them)
LANE_FIELDS = ("lr", "label_smoothing", "grad_penalty")


# ----------------------------------------------------------------------------- networks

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


# ----------------------------------------------------------------------------- loss pieces

def smooth_labels(y: jax.Array, alpha: float) -> jax.Array:
    """Binary label smoothing, two classes: y (1 - alpha) + alpha / 2 (0.2: 1 -> 0.9, 0 -> 0.1)."""
    return y * (1.0 - alpha) + 0.5 * alpha


def mixup(lam: jax.Array, perm: jax.Array, x: dict, y: jax.Array):
    """Blend sample i with sample perm[i] by lam[i]: inputs (every camera) and labels alike.

    x leaves `[n, ...]` float, y and lam `[n]`, perm a permutation of `range(n)`."""
    def blend(a):
        w = lam.reshape(lam.shape + (1,) * (a.ndim - 1))
        return w * a + (1.0 - w) * a[perm]
    return {k: blend(v) for k, v in x.items()}, blend(y)


def sample_mixup_lambda(key: jax.Array, alpha: float, n: int) -> jax.Array:
    """lam ~ Beta(alpha, alpha), one per sample. Beta(1, 1) is exactly U(0, 1): drawn as a
    uniform then, which skips the gamma sampler's rejection loop (cheaper to compile/run)."""
    if alpha == 1.0:
        return jax.random.uniform(key, (n,))
    return jax.random.beta(key, alpha, alpha, (n,))


def bce_with_logits(logits: jax.Array, targets: jax.Array) -> jax.Array:
    """mean of -[t log sigmoid(z) + (1 - t) log sigmoid(-z)] (soft targets allowed)."""
    return jnp.mean(optax.sigmoid_binary_cross_entropy(logits, targets))


def gradient_penalty(fn: Callable, x: dict):
    """WGAN-GP term of eq. 2 for a per-sample scalar function `fn(x) -> [n]`.

    -> (fn(x), mean_i (||grad_{x_i} fn(x)_i||_2 - 1)^2, norms [n]); the norm runs over every
    leaf of sample i. One backward pass of sum_i fn(x)_i gives all per-sample gradients, which
    holds because samples do not interact in the forward pass (no batch statistics)."""
    def total(inp):
        out = fn(inp)
        return jnp.sum(out), out
    grads, out = jax.grad(total, has_aux=True)(x)
    sq = sum(jnp.sum(g.reshape(g.shape[0], -1) ** 2, axis=-1) for g in jax.tree.leaves(grads))
    norms = jnp.sqrt(sq + _NORM_EPS)
    return out, jnp.mean((norms - 1.0) ** 2), norms


# ----------------------------------------------------------------------------- config/state

@dataclasses.dataclass(frozen=True)
class VICEConfig:
    """Appendix B defaults. Validated on construction (ValueError names field and range)."""

    lr: float = 3e-4
    batch_size: int = 256  # per side: 256 goals + 256 replay = 512
    mixup_alpha: float = 1.0  # Beta(alpha, alpha); 0 turns mixup off
    label_smoothing: float = 0.2
    grad_penalty: float = 10.0
    hidden: tuple[int, ...] = (256, 256)
    feature_dropout: float = 0.5
    head_dropout: float = 0.1
    encoder: str = "conv"
    encoder_kwargs: tuple = ()  # ((name, value), ...) for the encoder
    cameras: tuple[str, ...] | None = None  # None -> every camera of the obs spec
    augment: bool = True  # DrQ shifts before mixup

    def __post_init__(self):
        need = checker(self)
        need(0.0 < self.lr < 1.0, "lr", "in (0, 1)")
        need(isinstance(self.batch_size, int) and self.batch_size >= 1, "batch_size",
             "an int >= 1")
        need(self.mixup_alpha >= 0.0, "mixup_alpha", ">= 0 (0 disables mixup)")
        need(0.0 <= self.label_smoothing < 1.0, "label_smoothing", "in [0, 1)")
        need(self.grad_penalty >= 0.0, "grad_penalty", ">= 0")
        need(isinstance(self.hidden, tuple) and len(self.hidden) >= 1
             and all(isinstance(h, int) and h >= 1 for h in self.hidden),
             "hidden", "a non-empty tuple of ints >= 1")
        for f in ("feature_dropout", "head_dropout"):
            need(0.0 <= getattr(self, f) < 1.0, f, "in [0, 1)")
        need(self.encoder in VICE_ENCODERS, "encoder", f"one of {sorted(VICE_ENCODERS)}")
        check_encoder_kwargs(self)
        need(self.cameras is None or (isinstance(self.cameras, tuple) and len(self.cameras) >= 1
                                      and all(isinstance(c, str) for c in self.cameras)),
             "cameras", "None or a non-empty tuple of camera names")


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


def sample_goals(goals: dict, key: jax.Array, batch_size: int) -> dict:
    """Minibatch with replacement from a device-resident goal set {camera: [N, H, W, 3]};
    one index per sample shared by all cameras (their images are of the same moment)."""
    ns = {v.shape[0] for v in goals.values()}
    assert len(ns) == 1, f"goal cameras disagree on N: {ns}"
    idx = jax.random.randint(key, (batch_size,), 0, ns.pop())
    return {k: v[idx] for k, v in goals.items()}


# ----------------------------------------------------------------------------- factory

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
    tx = optax.adam(1.0)  # scaled by the lane's rate after (= optax.adam(rate))
    B = cfg.batch_size
    hp_of, hparams = lane_scalars(cfg, LANE_FIELDS)

    def to_float(obs):
        for c in cams:
            assert obs[c].dtype == jnp.uint8 and obs[c].shape[-3:] == shapes[c], \
                (c, obs[c].dtype, obs[c].shape, shapes[c])
        return {c: obs[c].astype(jnp.float32) / 255.0 for c in cams}

    def init(key) -> VICEState:
        x = {c: jnp.zeros((1,) + shapes[c], jnp.float32) for c in cams}
        params = clf.init(key, x, train=False)["params"]
        return VICEState(params=params, opt_state=tx.init(params), step=jnp.zeros((), jnp.int32))

    def logits(state: VICEState, obs: dict) -> jax.Array:
        """Deterministic (dropout off, no augmentation) logits of a batched uint8 obs dict."""
        return clf.apply({"params": state.params}, to_float(obs), train=False)

    def reward(state: VICEState, obs: dict) -> jax.Array:
        """log p(goal | obs) = log_sigmoid(logit) <= 0: the RL reward."""
        return jax.nn.log_sigmoid(logits(state, obs))

    def loss_fn(params, x, targets, dropout_key, hp=None):
        """bce(mixed, smoothed targets) + w * penalty, both on the one training forward pass
        (dropout on); grad_norm is reported as 0 when the penalty is off (a zero weight in
        the config, and none given per lane)."""
        def fn(inp):
            return clf.apply({"params": params}, inp, train=True, rngs={"dropout": dropout_key})
        if cfg.grad_penalty > 0 or "grad_penalty" in (hp or {}):
            out, gp, norms = gradient_penalty(fn, x)
        else:
            out, gp, norms = fn(x), jnp.zeros(()), jnp.zeros(())
        bce = bce_with_logits(out, targets)
        loss = bce + hp_of(hp)["grad_penalty"] * gp
        return loss, {"loss": loss, "bce": bce, "grad_penalty": gp,
                      "grad_norm": jnp.mean(norms)}

    def update(state: VICEState, goal_obs: dict, neg_obs: dict, key: jax.Array,
               hp: dict | None = None):
        """One classifier step on B goals (y = 1) + B replay observations (y = 0).

        Metrics: the training loss pieces, and accuracy / mean p(goal) of the state going in
        on the un-augmented, un-mixed batch with dropout off (what `reward` would say)."""
        for c in cams:
            assert goal_obs[c].shape[0] == B and neg_obs[c].shape[0] == B, \
                (c, goal_obs[c].shape, neg_obs[c].shape, B)
        k_aug, k_lam, k_perm, k_drop = jax.random.split(key, 4)
        both = {c: jnp.concatenate([goal_obs[c], neg_obs[c]]) for c in cams}  # goals first
        det = logits(state, both)
        if cfg.augment:  # one call over all 2B: every sample gets its own shift anyway
            both = drq.augment_obs(k_aug, both, cams)
        x = to_float(both)
        y = jnp.concatenate([jnp.ones((B,)), jnp.zeros((B,))])
        if cfg.mixup_alpha > 0:
            x, y = mixup(sample_mixup_lambda(k_lam, cfg.mixup_alpha, 2 * B),
                         jax.random.permutation(k_perm, 2 * B), x, y)
        h = hp_of(hp)
        targets = smooth_labels(y, h["label_smoothing"])
        grads, info = jax.grad(loss_fn, has_aux=True)(state.params, x, targets, k_drop, hp)
        upd, opt = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, jax.tree.map(lambda u: u * h["lr"], upd))
        p = jax.nn.sigmoid(det)
        correct = jnp.concatenate([det[:B] > 0, det[B:] <= 0])
        metrics = {**info, "accuracy": jnp.mean(correct.astype(jnp.float32)),
                   "p_goal_pos": jnp.mean(p[:B]), "p_goal_neg": jnp.mean(p[B:])}
        return state.replace(params=params, opt_state=opt, step=state.step + 1), metrics

    return VICE(init, update, reward, logits, hparams)
