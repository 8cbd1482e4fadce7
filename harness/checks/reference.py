"""Reference levels for learning curves: what policies that learn nothing score on a task.

A curve's success and return mean little without them. On valve_pose_a, holding the fingers
still in the neutral cup keeps the valve in the palm, and its random yaw start already has a
leg within 5 deg of the goal for about 1 start in 12 (the legs repeat every 120 deg); the
valve turns a few degrees as it settles in the cup, so "hold" ends within 5 deg in about
2% of episodes (256 starts, 2026-12-17). A learner below that has learnt to disturb the
valve, not to turn it. "random" (uniform actions every step) drops the object in most
episodes.

Scored by the training run's own evaluation (`harness.evaluate`: oracle starts, success on
the episode's last step, return until the episode ends), with the same starts for every
policy, so the levels and the curves are measured alike.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import batching, rewards
from harness.evaluate import make_evaluate
from harness.provenance import environment

POLICIES = ("hold", "random")


@dataclasses.dataclass(frozen=True)
class ReferenceAgent:
    """The agent interface `make_evaluate` calls, for the reference policies: its state is the
    policy's index in `POLICIES`, so one program scores them all (vmapped over the index)."""

    hold: np.ndarray  # env.hold_action()

    def act(self, policy, obs, key, deterministic: bool = True):
        n, size = obs["state"].shape[0], self.hold.shape[0]
        random = jax.random.uniform(key, (n, size), minval=-1.0, maxval=1.0)
        hold = jnp.broadcast_to(jnp.asarray(self.hold), (n, size))
        return jnp.where(policy == POLICIES.index("hold"), hold, random)


def reference_levels(task: str, episodes: int = 256, seed: int = 0, **overrides) -> dict:
    """-> {"task", "episodes", "episode_length", "seed", "env_config", "reward_scales", "env",
    "policies": {name: {"success", "success_stderr", "return", "return_stderr"}}} over
    `episodes` oracle starts, rounded up to whole batches (at most 32 envs a program on the
    CPU, so 16 a policy). Standard errors are over the episodes (success: binomial; return:
    from the batch means)."""
    if int(episodes) < 1:
        raise ValueError(f"episodes={episodes!r}; allowed: an integer >= 1")
    env = envs.make(task, **overrides)
    L = env.config.episode_length
    batch = max(1, batching.max_batch(int(episodes) * len(POLICIES)) // len(POLICIES))
    batch = min(batch, int(episodes))
    n_batches = math.ceil(int(episodes) / batch)
    evaluate = make_evaluate(env, ReferenceAgent(env.hold_action()), None,
                             lambda key, resets: env.reset(key), batch, L)
    # every policy gets the same key, so the same starts
    run = jax.jit(jax.vmap(evaluate, in_axes=(0, None, None, None)))
    per_batch = {"success": [], "return": []}
    for b in range(n_batches):
        res = run(jnp.arange(len(POLICIES)), None,
                  jax.random.fold_in(jax.random.PRNGKey(seed), b), {})
        for k in per_batch:
            per_batch[k].append(np.asarray(res[k], np.float64))
    success = np.stack(per_batch["success"])  # (batches, policies)
    ret = np.stack(per_batch["return"])
    n = n_batches * batch
    levels = {}
    for i, name in enumerate(POLICIES):
        p = float(success[:, i].mean())
        levels[name] = {
            "success": p, "success_stderr": math.sqrt(p * (1.0 - p) / n),
            "return": float(ret[:, i].mean()),
            "return_stderr": (float(ret[:, i].std(ddof=1) / math.sqrt(n_batches))
                              if n_batches > 1 else None)}
    return {"task": task, "episodes": n, "episode_length": L, "seed": int(seed),
            "env_config": dataclasses.asdict(env.config),
            # the scales in force (defaults filled in), since defaults may change
            "reward_scales": rewards.scales(env.task, env.config.reward_scales),
            "env": environment(), "policies": levels}


def format_levels(levels: dict) -> str:
    """One line per policy, for the terminal."""
    lines = [f"{levels['task']}: {levels['episodes']} episodes of {levels['episode_length']} "
             "steps, oracle starts"]
    for name, v in levels["policies"].items():
        err = v["return_stderr"]
        lines.append(f"  {name:7s} success {v['success']:.3f} +- {v['success_stderr']:.3f}   "
                     f"return {v['return']:.2f}" + (f" +- {err:.2f}" if err is not None else ""))
    return "\n".join(lines)


__all__ = ["POLICIES", "ReferenceAgent", "format_levels", "reference_levels"]
