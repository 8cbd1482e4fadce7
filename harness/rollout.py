"""Batched random-policy rollouts with auto-reset, one jit, scanned over control steps."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def make_random_rollout(env, num_envs: int, steps: int) -> Callable:
    """-> jitted `rollout(key) -> summary` over `num_envs` envs for `steps` control steps.

    Actions are uniform in [-1, 1]; an env that terminates restarts in place from its first
    reset state (as Brax's AutoResetWrapper does: resetting every env every step would also
    re-render every camera each step, doubling the cost a pixel benchmark measures), so the
    physics keeps running the scene a policy would see. The summary holds per-step means of
    `success`, the count of episodes ended, the count of NaN resets and, for a pixel env, the
    mean pixel value: every step's images feed the output, so XLA cannot drop the rendering
    (a loop-carried image that nothing reads is dead code, and benchmarks would time physics
    alone).
    """
    cams = [k for k in env.observation_size if k != "state"] if isinstance(
        env.observation_size, dict) else []
    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)

    for name, v in (("num_envs", num_envs), ("steps", steps)):
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"{name}={v!r}: allowed an int >= 1")
    def rollout(key):
        key, k0 = jax.random.split(key)
        first = reset(jax.random.split(k0, num_envs))

        def body(carry, _):
            state, key = carry
            key, ka = jax.random.split(key)
            action = jax.random.uniform(ka, (num_envs, env.action_size), minval=-1, maxval=1)
            state = step(state, action)
            done = state.done > 0
            pix = sum((jnp.mean(state.obs[c], dtype=jnp.float32) for c in cams),
                      jnp.float32(0.0)) / max(len(cams), 1)
            out = (state.metrics["success"].mean(), done.sum(), state.metrics["nan_reset"].sum(),
                   state.reward.mean(), pix)
            state = jax.tree.map(
                lambda f, s: jnp.where(done.reshape((-1,) + (1,) * (s.ndim - 1)), f, s),
                first, state)
            return (state, key), out

        (state, _), (success, ended, nans, reward, pix) = jax.lax.scan(
            body, (first, key), None, length=steps)
        finite = jnp.all(jnp.isfinite(state.obs["state"]))
        out = {"success": success.mean(), "episodes_ended": ended.sum(),
               "nan_resets": nans.sum(), "mean_reward": reward.mean(), "obs_finite": finite}
        return {**out, "mean_pixel": pix.mean()} if cams else out

    return jax.jit(rollout)
