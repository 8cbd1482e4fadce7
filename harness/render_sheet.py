"""Side-by-side camera images of a few random states, for a person to check the scene."""

from __future__ import annotations

import pathlib

import cv2
import jax
import numpy as np

import envs
from envs import render, rollout


def contact_sheet(task: str, out: pathlib.Path, states: int = 4, size: int = 128,
                  seed: int = 0, random_steps: int = 5) -> pathlib.Path:
    """Rows = random states (reset + a few random actions), columns = overhead | palm."""
    out = pathlib.Path(out)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ValueError(f"--out {out}: allowed suffixes .png, .jpg")
    env = envs.make(task)
    key, k0 = jax.random.split(jax.random.PRNGKey(seed))
    state, _ = jax.jit(lambda k0, key: rollout.rollout(
        env, rollout.random_actions(env), rollout.reset(env, k0, states),
        jax.random.split(key, random_steps)))(k0, key)
    cams = []
    for cam in ("overhead", "palm"):
        fn = jax.jit(jax.vmap(lambda d, c=cam: render.render_camera(env.mjx_model, d, c,
                                                                      size, size)[0]))
        cams.append(np.asarray(fn(state.pipeline_state)))
    sheet = np.concatenate([np.concatenate(list(c), axis=0) for c in cams], axis=1)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise ValueError(f"--out {out}: could not write the image there")
    return out
