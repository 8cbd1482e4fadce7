"""Ground-truth evaluation of the deterministic policy (every `eval_every` env steps).

The paper evaluates success at fixed intervals with the success criteria of appendix A; in
simulation the criterion is exact (`state.metrics["success"]`). An episode that ends early
(the object left the palm) counts as a failure; success is read on the episode's last step.
Binary success moves late; the rows also carry what shows progress before it: the share of
steps inside the criterion, the drop rate and the task's error on the last step (angle error
in degrees for in-hand tasks, distance to the centre or to the palm in metres otherwise).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import rollout

# the metric whose value on an episode's last step is its row's "final_error", by task kind
FINAL_ERROR = {"inhand": "angle_error", "reposition": "centre_distance",
               "pickup": "palm_distance"}


def make_evaluate(env, agent, vice, reset_env, episodes: int, episode_length: int,
                  seed_axis: str | None = None):
    """-> evaluate(agent_state, vice_state, key, resets) -> {"success", "return",
    "success_steps", "drop_rate", "final_error"[, "vice_reward"]} (means) over `episodes`
    fresh episodes run side by side, each started by the run's own reset (one seed's agent;
    vmap the result over seeds, with `axis_name=seed_axis` if given). Steps stop once every
    episode (of every seed, with `seed_axis`) has ended. It takes the learners' states, not
    the training carry, so its program depends on the env, the networks and the evaluation
    settings only, not on the buffers or the env loop."""
    L = episode_length
    error_key = FINAL_ERROR[env.task.kind]

    def evaluate(agent_state, vice_state, key, resets):
        keys = jax.random.split(key, episodes)
        state = jax.vmap(reset_env, in_axes=(0, None))(keys, resets)
        zeros = jnp.zeros((episodes,), jnp.float32)

        def policy(state, t):
            # a key a step: a deterministic actor ignores it, a reference policy may not
            return agent.act(agent_state, state.obs, jax.random.fold_in(key, t),
                             deterministic=True), None

        def add(sums, state, action, aux, nxt, alive):
            on = alive.astype(jnp.float32)
            sums = {**sums, "return": sums["return"] + nxt.reward * on,
                    # success on the episode's step L-1 (0 if it ended before)
                    "success": nxt.metrics["success"] * on,
                    "success_steps": sums["success_steps"] + nxt.metrics["success"] * on,
                    # an episode ends before step L only by its done (a drop; for
                    # reposition, the valve off the table)
                    "drop": jnp.maximum(sums["drop"], (nxt.done > 0) * on),
                    "final_error": jnp.where(alive, nxt.metrics[error_key],
                                             sums["final_error"])}
            if vice is not None:
                # the classifier's view of the same frames: its mean log p(goal | obs)
                sums["vice_reward"] = sums["vice_reward"] + vice.reward(vice_state, nxt.obs) * on
                sums["alive"] = sums["alive"] + on
            return sums

        sums0 = {"return": zeros, "success": zeros, "success_steps": zeros, "drop": zeros,
                 "final_error": zeros}
        if vice is not None:
            sums0 = {**sums0, "vice_reward": zeros, "alive": zeros}
        t, _, sums = rollout.episodes(env, policy, state, L, add, sums0, key, seed_axis)
        # the loop stops early only when every episode has ended: none reached step L-1
        res = {"success": jnp.where(t >= L, jnp.mean(sums["success"]), 0.0),
               "return": jnp.mean(sums["return"]),
               "success_steps": jnp.mean(sums["success_steps"]) / L,
               "drop_rate": jnp.mean(sums["drop"]),
               "final_error": jnp.mean(sums["final_error"])}
        if vice is not None:
            res["vice_reward"] = jnp.sum(sums["vice_reward"]) / jnp.maximum(
                jnp.sum(sums["alive"]), 1.0)
        return res

    return evaluate
