"""Runs the scripted pick-up expert in the batched MJX env (demos, tests, benchmarks)."""

from __future__ import annotations

import functools

import jax
import numpy as np

import envs
from envs import expert, rollout

EXPERT_STEPS = expert.N_STEPS  # control steps (7 s) to approach, grasp and lift


def expert_policy(env):
    """-> `policy(state) -> action` (unbatched) reading the privileged physics state."""
    body = env.mj_model.body("object").id
    wrist_u = np.array([env.mj_model.actuator(n).id for n in ("wrist_x", "wrist_y",
                                                              "wrist_z")])
    name = env.task.object

    def policy(state):
        d = state.pipeline_state
        return expert.pickup_action(name, state.info["t"], d.xpos[body], d.xquat[body],
                                    d.ctrl[wrist_u], env.config.wrist_step)

    return policy


@functools.lru_cache(maxsize=None)
def _compiled(task: str, num_envs: int, steps: int, overrides: tuple):
    env = envs.make(task, **dict(overrides))
    action = jax.vmap(expert_policy(env))

    def run(key):
        return rollout.rollout(
            env, lambda s, _: (action(s), None), rollout.reset(env, key, num_envs),
            record=lambda s, a, aux, nxt, _: (nxt.obs, a, nxt.metrics["success"]),
            length=steps)

    return env, jax.jit(run)


def run_expert(task: str, num_envs: int, seed: int = 0, steps: int = EXPERT_STEPS,
               **overrides):
    """-> (final state, (obs, actions, success) per step), batched over `num_envs` starts."""
    if envs.get_task(task).kind != "pickup":
        raise ValueError(f"task={task!r}; allowed: pickup_valve, pickup_tpipe, "
                         "pickup_football")
    _, fn = _compiled(task, num_envs, steps, tuple(sorted(overrides.items())))
    return fn(jax.random.PRNGKey(seed))


def evaluate_expert(task: str, starts: int, seed: int = 0, **overrides):
    """-> (success rate, per-start success bool array) at the end of the episode."""
    final, _ = run_expert(task, starts, seed, **overrides)
    ok = np.asarray(final.metrics["success"]) > 0.5
    return float(ok.mean()), ok


__all__ = ["EXPERT_STEPS", "evaluate_expert", "expert_policy", "run_expert"]
