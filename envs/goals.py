"""Goal images by the paper's procedure (appendix E), batched across envs.

Per iteration: the object is placed in the palm in the goal pose, the fingers close around it
for 1 s, random finger actions run for 1.5 s, then both cameras take a picture. The paper
took 25 images per iteration until it had 400; here the iterations run side by side (one env
each), so 400 images take 16 iterations of 25 envs in one batched program. Each image comes
with its ground-truth angle error and in-palm flag, so the set's quality can be measured.
"""

from __future__ import annotations

import functools
import math
import pathlib

import cv2
import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import batching, render, rollout
from envs.env import CAMERAS

CLOSED = (0.0, 0.9, 0.8, 0.6)  # a loose cage around the object (abduction, MCP, PIP, DIP)
CLOSE_STEPS, RANDOM_STEPS = 10, 15  # 1 s and 1.5 s at 10 Hz
# random actions: uniform +-RANDOM_SCALE (of the [-1, 1] range) about CLOSED; the paper
# gives no scale. `collect(finger_scale=...)` (a run's run.goal_finger_scale) sets another
RANDOM_SCALE = 0.15
FORMAT_VERSION = 1


@functools.lru_cache(maxsize=8)
def _rollout(task: str, image_size: int, render_method: str, finger_scale: float):
    env = envs.make(task, reset_offset=0.0, finger_noise=0.0, render_method=render_method)
    obj_q = env.mj_model.jnt_qposadr[env.mj_model.joint("object").id]
    yaw = envs.tasks.goal_yaw(task)
    goal_quat = jnp.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    closed = env.finger_action(jnp.asarray(CLOSED * 4))

    def one(key):
        k0, k1 = jax.random.split(key)
        state = env.reset(k0)
        d = state.pipeline_state
        state = state.replace(pipeline_state=d.replace(
            qpos=d.qpos.at[obj_q + 3:obj_q + 7].set(goal_quat)))

        # one scan for both phases (noise off while closing), so the env step is compiled
        # once: two scans inlined it twice, doubling this program's compile time on a CPU
        steps = CLOSE_STEPS + RANDOM_STEPS
        keys = jnp.concatenate([jnp.broadcast_to(k1, (CLOSE_STEPS,) + k1.shape),
                                jax.random.split(k1, RANDOM_STEPS)])

        def policy(s, tk):
            t, k = tk
            noise = jax.random.uniform(k, closed.shape, minval=-finger_scale,
                                       maxval=finger_scale)
            return jnp.where(t < CLOSE_STEPS, closed, jnp.clip(closed + noise, -1, 1)), None

        state, _ = rollout.rollout(env, policy, state, (jnp.arange(steps), keys),
                                   batched=False)
        images = {cam: render.render_camera(env.mjx_model, state.pipeline_state, cam,
                                            image_size, image_size,
                                            method=env.config.render_method)[0]
                  for cam in CAMERAS}
        return images, state.metrics["angle_error"], state.metrics["in_palm"]

    return jax.jit(jax.vmap(one))


def collect(task: str, num_images: int = 400, image_size: int = 64, seed: int = 0,
            render_method: str = envs.EnvConfig.render_method,
            finger_scale: float = RANDOM_SCALE) -> dict:
    """-> {"overhead", "palm": uint8[N, S, S, 3], "angle_error", "in_palm", "success"}.

    `render_method` is the env option of that name (same images, only the speed differs),
    so a run's `env.render_method` reaches its goal collection too. `finger_scale`: the
    random finger actions' half-width about the closed cage (RANDOM_SCALE)."""
    if envs.TASK_SPECS.get(task) is None or envs.TASK_SPECS[task].kind != "inhand":
        inhand = [t for t in envs.ALL_TASKS if envs.TASK_SPECS[t].kind == "inhand"]
        raise ValueError(f"task={task!r} has no goal images; allowed: {', '.join(inhand)}")
    envs.make_config(image_size=image_size, render_method=render_method)  # validates both
    if num_images < 1:
        raise ValueError(f"num_images={num_images}; allowed: >= 1")
    if not 0.0 <= finger_scale <= 1.0:
        raise ValueError(f"finger_scale={finger_scale}; allowed: 0..1")
    fn = _rollout(task, image_size, render_method, float(finger_scale))
    keys = jax.random.split(jax.random.PRNGKey(seed), num_images)
    images, angle, in_palm = batching.map_chunks(fn, keys, batching.max_batch(num_images))
    angle, in_palm = np.asarray(angle), np.asarray(in_palm) > 0.5
    out = {cam: np.asarray(images[cam]) for cam in CAMERAS}
    out.update(angle_error=angle, in_palm=in_palm,
               success=(angle <= envs.tasks.SUCCESS_DEG) & in_palm)
    return out


def save(goals: dict, out_dir, task: str) -> tuple[pathlib.Path, pathlib.Path]:
    """Writes `goals-<task>.npz` (compressed, versioned) and a contact sheet PNG."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = out_dir / f"goals-{task}.npz"
    np.savez_compressed(data, format_version=FORMAT_VERSION, task=task, **goals)
    n = min(25, len(goals["angle_error"]))
    tiles = [np.concatenate([goals[c][i] for c in CAMERAS], axis=1) for i in range(n)]
    cols = 5
    rows = [np.concatenate(tiles[r:r + cols] + [np.zeros_like(tiles[0])] *
                           (cols - len(tiles[r:r + cols])), axis=1)
            for r in range(0, n, cols)]
    sheet = out_dir / f"goals-{task}.png"
    cv2.imwrite(str(sheet), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))
    return data, sheet
