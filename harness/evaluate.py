"""Ground-truth evaluation of the deterministic policy (every `eval_every` env steps).

The paper evaluates success at fixed intervals with the success criteria of appendix A; in
simulation the criterion is exact (`state.metrics["success"]`). An episode that ends early
(the object left the palm) counts as a failure; success is read on the episode's last step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def make_evaluate(env, agent, vice, reset_env, episodes: int, episode_length: int):
    """-> evaluate(carry, key, resets) -> {"success", "return"[, "vice_reward"]} over
    `episodes` fresh episodes run side by side, each started by the run's own reset (one
    seed's agent; vmap the result over seeds)."""
    L = episode_length

    def evaluate(carry, key, resets):
        keys = jax.random.split(key, episodes)
        state = jax.vmap(reset_env, in_axes=(0, None))(keys, resets)

        def step(c, _):
            state, alive = c
            action = agent.act(carry.agent, state.obs, key, deterministic=True)
            nxt = jax.vmap(env.step)(state, action)
            out = {"reward_gt": nxt.reward * alive, "success": nxt.metrics["success"] * alive}
            if vice is not None:
                # the classifier's view of the same frames: its mean log p(goal | obs)
                out["vice_reward"] = vice.reward(carry.vice, nxt.obs) * alive
                out["alive"] = alive.astype(jnp.float32)
            last = (nxt.done > 0) | (nxt.info["t"] >= L)
            keep = lambda a, b: jnp.where(alive.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
            return (jax.tree.map(keep, nxt, state), alive & ~last), out

        _, out = jax.lax.scan(step, (state, jnp.ones((episodes,), bool)), None, length=L)
        res = {"success": jnp.mean(out["success"][-1]),
               "return": jnp.mean(jnp.sum(out["reward_gt"], 0))}
        if vice is not None:
            res["vice_reward"] = jnp.sum(out["vice_reward"]) / jnp.maximum(
                jnp.sum(out["alive"]), 1.0)
        return res

    return evaluate
