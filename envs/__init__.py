"""The simulated world: MJCF scene, tasks, batched envs and scripted experts.

    env = envs.make("valve_pose_a", privileged=True)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
"""

from __future__ import annotations

from envs.config import FIELDS as OVERRIDES
from envs.config import EnvConfig, make_config
from envs.tasks import TASK_SPECS, TASKS, angle_error_deg, get_task


def make(name: str, **overrides):
    """A Brax-compatible, unbatched env for task `name` (see `envs.TASKS`).

    Overrides are flat `EnvConfig` fields (`envs.OVERRIDES`); anything else is a ValueError
    that lists the valid names.
    """
    from envs.env import HandEnv  # MJX import deferred so `import envs` stays light

    task = get_task(name)
    return HandEnv(task, make_config(**overrides))


__all__ = ["EnvConfig", "OVERRIDES", "TASKS", "TASK_SPECS", "angle_error_deg", "make"]
