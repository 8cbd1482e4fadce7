"""The simulated world: MJCF scene, tasks, batched envs and scripted experts.

    env = envs.make("valve_pose_a", privileged=True)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
"""

from __future__ import annotations

import contextlib
import functools
import io

from envs import batching as _batching

# before anything creates jax's CPU client: its thread pool sized past jaxlib 0.10's LAPACK
# deadlock (envs/batching.py)
_batching.configure_cpu_pool()

# mujoco.mjx prints "Failed to import warp" to stdout on import when the optional warp-lang
# is absent (the default here); imported once, quietly, before anything else imports it
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401

from envs.config import FIELDS as OVERRIDES
from envs.config import EnvConfig, make_config
from envs.tasks import ALL_TASKS, TASK_SPECS, TASKS, VALVE_GOAL_TASKS, angle_error_deg, get_task


def make(name: str, **overrides):
    """A Brax-compatible, unbatched env for task `name` (`envs.ALL_TASKS`: the paper's eight
    in `envs.TASKS`, then generated valve goals in `envs.VALVE_GOAL_TASKS`).

    Overrides are flat `EnvConfig` fields (`envs.OVERRIDES`); anything else is a ValueError
    that lists the valid names.

    Equal (task, config) give the same env object: an env is fixed at construction (its MJX
    model is put on the device then), and sharing it lets every program of a process that
    steps it reuse one trace of its jitted reset and step (a few seconds each on a CPU).
    """
    return _built(get_task(name), make_config(**overrides))


@functools.lru_cache(maxsize=32)
def _built(task, config):
    from envs.env import HandEnv  # MJX import deferred so `import envs` stays light

    return HandEnv(task, config)


__all__ = ["ALL_TASKS", "EnvConfig", "OVERRIDES", "TASKS", "TASK_SPECS", "VALVE_GOAL_TASKS",
           "angle_error_deg", "make"]
