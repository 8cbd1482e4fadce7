"""Behaviour cloning of the pick-up reset policy (paper section 4, appendix F).

Policy: ObsEncoder (one conv encoder per camera + the proprioceptive entries, standardised
with dataset statistics) -> MLP(256, 256) -> Dense(|A|) -> tanh, a deterministic mean.

Loss: mean squared error between that mean and the expert action. Why MSE and not a
Gaussian NLL: the demonstrator (the scripted expert) is deterministic and unimodal and the
reset rolls the policy out deterministically, so a learned variance would only re-weight
the samples (NLL down-weights the hard, high-error steps, which are exactly the contact
moments a reset must get right) without changing the action that is executed.

Why standardise the non-camera inputs: they mix radians (~1), metres (wrist and object
positions, ~0.05) and quaternions; a raw MLP learns the centimetre-level xy tracking the
grasp needs very slowly. Mean/std come from the training set at `init` and live in the
params (so the multi- and single-object policies carry their own), untouched by the
optimiser. With cameras, DrQ random shifts augment every minibatch.

`make_bc(config, obs_spec, action_size) -> BC(init, update, act, loss)`, all pure:
  init(key, dataset=None) -> BCState   (dataset: {"obs": {k: [M, ...]}, "action": [M, A]})
  update(state, batch, key) -> (state, metrics)
  act(params, obs) -> actions           (batched obs leaves [n, ...] -> [n, A] in (-1, 1))
  loss(params, batch, key) -> (loss, metrics)
`train(bc, state, dataset, key, steps)` runs a jitted scan of minibatch updates drawn
uniformly (with replacement) from a device-resident flat dataset.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from algos import drq
from algos.encoders import ENCODERS, ObsEncoder, pixel_keys
from algos.networks import MLP
from algos.validate import checker

STD_FLOOR = 1e-2  # a (near-)constant input feature is centred, not blown up


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Validated on construction (ValueError names the field and its range)."""

    lr: float = 3e-4
    batch_size: int = 256
    steps: int = 10_000
    hidden: tuple[int, ...] = (256, 256)
    layer_norm: bool = False
    encoder: str = "conv"
    encoder_kwargs: tuple = ()  # ((name, value), ...) for the encoder factory
    augment: bool = True  # DrQ shifts when there are cameras
    normalize: bool = True  # standardise proprioceptive inputs with dataset statistics

    def __post_init__(self):
        need = checker(self)
        need(0.0 < self.lr < 1.0, "lr", "in (0, 1)")
        need(isinstance(self.batch_size, int) and self.batch_size >= 1, "batch_size",
             "an int >= 1")
        need(isinstance(self.steps, int) and self.steps >= 0, "steps", "an int >= 0")
        need(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden),
             "hidden", "a non-empty tuple of ints >= 1")
        need(self.encoder in ENCODERS, "encoder", f"one of {sorted(ENCODERS)}")


@flax.struct.dataclass
class BCState:
    params: dict  # {"net": flax params, "norm": {key: {"mean", "std"}}}
    opt_state: optax.OptState  # over params["net"] only
    step: jax.Array


class BC(NamedTuple):
    init: Callable
    update: Callable
    act: Callable
    loss: Callable
    config: BCConfig
    cameras: tuple
    obs_spec: tuple  # ((name, shape, dtype name), ...): what `act` expects, hashable


class _Policy(nn.Module):
    cameras: tuple
    hidden: tuple
    action_size: int
    layer_norm: bool
    encoder: str
    encoder_kwargs: tuple

    @nn.compact
    def __call__(self, obs):
        x = ObsEncoder(self.cameras, self.encoder, self.encoder_kwargs)(obs)
        x = MLP(self.hidden, self.layer_norm)(x)
        return jnp.tanh(nn.Dense(self.action_size, name="head")(x))


def make_bc(config: BCConfig, obs_spec: dict, action_size: int) -> BC:
    """Bind the static layout; `obs_spec` maps names to objects with `.shape`/`.dtype`
    (unbatched)."""
    cfg = config
    if action_size < 1:
        raise ValueError(f"action_size must be >= 1; got {action_size}")
    cams = pixel_keys(obs_spec)
    proprio = tuple(sorted(k for k in obs_spec if k not in cams))
    net = _Policy(cams, tuple(cfg.hidden), action_size, cfg.layer_norm, cfg.encoder,
                  tuple(cfg.encoder_kwargs))
    tx = optax.adam(cfg.lr)

    def stats(dataset):
        out = {}
        for k in proprio:
            shape = tuple(obs_spec[k].shape)
            if dataset is None or not cfg.normalize:
                out[k] = {"mean": jnp.zeros(shape), "std": jnp.ones(shape)}
            else:
                x = jnp.asarray(dataset["obs"][k], jnp.float32)
                out[k] = {"mean": x.mean(0), "std": jnp.maximum(x.std(0), STD_FLOOR)}
        return out

    def standardise(norm, obs):
        return {k: ((jnp.asarray(v, jnp.float32) - norm[k]["mean"]) / norm[k]["std"]
                    if k in norm else v) for k, v in obs.items()}

    def act(params, obs):
        """Batched obs -> deterministic actions in (-1, 1)."""
        return net.apply({"params": params["net"]}, standardise(params["norm"], obs))

    def init(key, dataset=None) -> BCState:
        obs = {k: jnp.zeros((1,) + tuple(v.shape), v.dtype) for k, v in obs_spec.items()}
        params = {"net": net.init(key, obs)["params"], "norm": stats(dataset)}
        return BCState(params=params, opt_state=tx.init(params["net"]),
                       step=jnp.zeros((), jnp.int32))

    def loss(params, batch, key):
        """mean over batch and action dims of (pi(obs) - a_expert)^2."""
        obs = batch["obs"]
        if cfg.augment and cams:
            obs = drq.augment_obs(key, obs, cams)
        err = act(params, obs) - batch["action"]
        mse = jnp.mean(err ** 2)
        return mse, {"bc_loss": mse, "abs_error": jnp.mean(jnp.abs(err))}

    def update(state: BCState, batch: dict, key: jax.Array):
        assert batch["action"].shape[-1] == action_size, batch["action"].shape
        net_loss = lambda p: loss({"net": p, "norm": state.params["norm"]}, batch, key)
        grads, metrics = jax.grad(net_loss, has_aux=True)(state.params["net"])
        upd, opt = tx.update(grads, state.opt_state, state.params["net"])
        p = optax.apply_updates(state.params["net"], upd)
        return (state.replace(params={**state.params, "net": p}, opt_state=opt,
                              step=state.step + 1), metrics)

    spec = tuple((k, tuple(v.shape), jnp.dtype(v.dtype).name) for k, v in sorted(obs_spec.items()))
    return BC(init, update, act, loss, cfg, cams, spec)


@functools.partial(jax.jit, static_argnames=("bc", "steps"))
def _train(bc: BC, state: BCState, dataset: dict, key: jax.Array, steps: int):
    m = dataset["action"].shape[0]
    b = bc.config.batch_size

    def body(state, k):
        k_idx, k_upd = jax.random.split(k)
        idx = jax.random.randint(k_idx, (b,), 0, m)
        batch = jax.tree.map(lambda x: x[idx], dataset)
        return bc.update(state, batch, k_upd)

    return jax.lax.scan(body, state, jax.random.split(key, steps))


def train(bc: BC, state: BCState, dataset: dict, key: jax.Array, steps: int | None = None):
    """`steps` (default config.steps) minibatch updates as one jitted scan; the dataset is
    an argument, not a closed-over constant, so it is not baked into the program.
    -> (state, metrics with a leading [steps] axis)."""
    steps = bc.config.steps if steps is None else int(steps)
    m = dataset["action"].shape[0]
    if m < 1:
        raise ValueError("empty BC dataset")
    for k, v in dataset["obs"].items():
        assert v.shape[0] == m, f"obs[{k!r}] has {v.shape[0]} rows, actions {m}"
    return _train(bc, state, jax.device_put(dataset), key, steps)


__all__ = ["BC", "BCConfig", "BCState", "make_bc", "train"]
