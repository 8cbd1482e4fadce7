"""The rewards the agent learns from, per minibatch row (relabelling, Algorithm 1).

Online rows and prior rows of the same object are rewarded for the run's own task: by the
current VICE classifier (of their next frame) in a VICE run, by the task's ground-truth
in-hand reward (of their stored object states) in a ground-truth run. Other prior rows keep
the static reward their run gave them, as in the paper.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import rewards as env_rewards
from harness.config import TrainConfig
from harness.prior import OBJECT_FIELD

OBJECT_OF = np.array([envs.TASK_SPECS[t].object for t in envs.ALL_TASKS])  # by TASK_IDS
KIND_OF = np.array([envs.TASK_SPECS[t].kind for t in envs.ALL_TASKS])


def same_object_ids(task: str) -> np.ndarray:
    """Task ids whose prior data is rewarded live by the current classifier."""
    return np.flatnonzero(OBJECT_OF == envs.TASK_SPECS[task].object)


def ground_truth_ids(task: str) -> np.ndarray:
    """Task ids whose prior rows a ground-truth run of `task` rewards for `task`: in-hand
    tasks of its object (their rows store what an in-hand reward needs); none unless `task`
    is in-hand. Other rows keep the reward their run gave them, as other objects' rows do
    under VICE."""
    if envs.TASK_SPECS[task].kind != "inhand":
        return np.zeros((0,), np.int64)
    return np.flatnonzero((OBJECT_OF == envs.TASK_SPECS[task].object) & (KIND_OF == "inhand"))


def make_relabel(cfg: TrainConfig, env, vice):
    """-> relabel(vice_state, batch) -> (batch with the rewards to learn from, their mean)
    for the run `cfg` on `env` (`vice`: its classifier, None for ground truth)."""
    if cfg.run.reward == "vice":
        live_ids = jnp.asarray(same_object_ids(cfg.task))
        absorbing = cfg.run.vice_terminal == "absorbing"
        return lambda vice_state, batch: vice_rewards(vice, vice_state, batch, live_ids,
                                                      absorbing)
    task_reward = None
    if env.task.kind == "inhand":
        task_reward = functools.partial(env_rewards.inhand_reward, env.task, env_rewards.scales(
            env.task, env.config.reward_scales))
    gt_ids = jnp.asarray(ground_truth_ids(cfg.task))
    return lambda vice_state, batch: ground_truth_rewards(task_reward, batch, gt_ids)


def ground_truth_rewards(task_reward, batch: dict, ids) -> tuple[dict, jax.Array]:
    """-> (the minibatch with the rewards a ground-truth run learns from, their mean).

    Prior rows of a task in `ids` (`ground_truth_ids`) get `task_reward` (the run's own
    in-hand reward, `envs.rewards.inhand_reward` bound to its task) of their stored object
    states, exactly as VICE relabels them with its classifier; rows whose stored object state
    is not finite and other prior rows keep their static reward; online rows keep the env's."""
    obj = batch.get(OBJECT_FIELD)
    if task_reward is None or obj is None:
        return batch, jnp.mean(batch["reward"])
    new = task_reward(obj[..., 0:4], obj[..., 5:9], obj[..., 9], batch["terminal"])
    use = (batch["is_prior"] & jnp.isin(batch["task_id"], ids)
           & jnp.all(jnp.isfinite(obj), axis=-1))
    out = {**batch, "reward": jnp.where(use, new, batch["reward"])}
    return out, jnp.mean(out["reward"])


def vice_rewards(vice, vice_state, batch: dict, live_ids,
                 absorbing: bool) -> tuple[dict, jax.Array]:
    """-> (the minibatch with the rewards the agent learns from, their per-step mean).

    With a classifier (`vice` not None): online rows and prior rows of the same object
    (`task_id` in `live_ids`) get the current classifier's reward of their next frame, other
    objects' prior rows keep their static reward; with `absorbing`, terminal (drop) rows
    are flagged `absorbing` for the critic (`algos.rlpd`: the dropped state is kept for
    ever, at its frame's reward, instead of being worth nothing after it). Without a
    classifier the batch is unchanged."""
    if vice is None:
        return batch, jnp.mean(batch["reward"])
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), batch["next_obs"])
    live = vice.reward(vice_state, flat).reshape(batch["reward"].shape)
    is_live = ~batch["is_prior"] | jnp.isin(batch["task_id"], live_ids)
    out = {**batch, "reward": jnp.where(is_live, live, batch["reward"])}
    if absorbing:
        out["absorbing"] = batch["terminal"].astype(jnp.float32)
    return out, jnp.mean(out["reward"])
