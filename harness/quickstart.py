"""The main job on the embedded default: a short random-policy rollout of every task."""

from __future__ import annotations

import time

import jax

import envs
from harness.rollout import make_random_rollout


def quickstart(num_envs: int = 8, steps: int = 20, tasks=envs.TASKS, log=print) -> dict:
    for name, v in (("envs", num_envs), ("steps", steps)):
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"--{name} {v!r}: allowed an int >= 1")
    log(f"jax {jax.__version__} on {jax.default_backend()}; {num_envs} envs x {steps} "
        f"control steps (0.1 s each) per task, random actions")
    results = {}
    for name in tasks:
        env = envs.make(name)
        fn = make_random_rollout(env, num_envs, steps)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(jax.random.PRNGKey(0)))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(jax.random.PRNGKey(1)))
        secs = time.perf_counter() - t0
        rate = num_envs * steps / secs
        results[name] = {"ctrl_steps_per_s": rate, "success": float(out["success"]),
                         "episodes_ended": int(out["episodes_ended"]),
                         "nan_resets": int(out["nan_resets"])}
        log(f"{name:18s} {rate:8.0f} ctrl steps/s  success {float(out['success']):.2f}  "
            f"episodes ended {int(out['episodes_ended']):3d}  NaN resets "
            f"{int(out['nan_resets'])}  (compile {compile_s:.0f} s)")
    return results
