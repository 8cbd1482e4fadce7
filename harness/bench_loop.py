"""`reboot bench loop`: env steps/s of the whole REBOOT iteration (Algorithm 1), the number
that says how long a run takes.

Why: the update and render benchmarks time pieces; a training run pays for them together,
plus the env step at a few envs (one per seed), the acting forward pass, the replay writes
and, with VICE, the relabelling and the classifier step. This times the compiled training
iteration itself (`train.compiled`, the program `reboot train` runs) on oracle resets, with
goal images of the right shape but no content (only the time is measured), after one
warm-up episode per seed so the learning steps sample a filled buffer.

Env steps are the in-hand steps the seeds actually took (episodes that end early in a
drop count their live steps only); `loop_steps` are the episode loop's trips (the longest
episode of each iteration: every seed waits for it).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from harness import config as config_lib


def _config(preset: str, task: str, seeds: int, seed_batch: int, pixels: bool,
            image_size: int, envs_per_seed: int = 1) -> config_lib.TrainConfig:
    sets = {"run.seeds": seeds, "run.seed_batch": seed_batch, "run.pixels": pixels,
            "run.envs_per_seed": envs_per_seed}
    if pixels:
        sets["run.image_size"] = image_size
    else:
        sets.update({"run.reward": "ground_truth", "env.privileged": True})
    return config_lib.build(preset, task, sets)


def measure(cfg: config_lib.TrainConfig, iterations: int) -> dict:
    """Time `iterations` learning iterations of `cfg`'s compiled program (after a warm-up
    episode and one compiling iteration)."""
    from harness import train

    r, n = cfg.run, cfg.run.seeds
    c = train.compiled(cfg, max(r.prior_capacity, 4))
    prior = c.programs.prior.init()
    s = r.image_size
    goals = ({cam: jnp.zeros((r.goal_images, s, s, 3), jnp.uint8) for cam in ("overhead", "palm")}
             if r.reward == "vice" else {})
    carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(n) + r.seed))
    use_prior, until = jnp.ones((n,), bool), jnp.full((n,), 2**30, jnp.int32)

    def step(carry, learn):
        return c.iteration(carry, prior, goals, jnp.asarray(learn), {}, use_prior, until)

    t0 = time.perf_counter()
    carry, _ = step(carry, False)  # compile + warm-up episode: random actions, stored
    carry, m = step(carry, True)  # the learning branch runs once before timing
    jax.block_until_ready(carry)
    compile_s = time.perf_counter() - t0
    steps, trips = 0, 0
    t0 = time.perf_counter()
    for _ in range(iterations):
        carry, m = step(carry, True)
        taken = np.asarray(m["episode_steps"])  # blocks: the iteration has finished
        steps, trips = steps + int(taken.sum()), trips + int(np.max(m["loop_steps"]))
    secs = time.perf_counter() - t0
    return {"seeds": n, "seed_batch": r.seed_batch or n, "envs_per_seed": r.envs_per_seed,
            "pixels": r.pixels,
            "image_size": r.image_size if r.pixels else None, "reward": r.reward,
            "utd": cfg.agent.utd, "batch_size": cfg.agent.batch_size,
            "iterations": iterations, "env_steps": steps, "loop_steps": trips,
            "seconds": secs, "first_seconds": compile_s,
            "env_steps_per_s": steps / secs, "env_steps_per_s_per_seed": steps / secs / n,
            "loop_steps_per_s": trips / secs,
            "critic_updates_per_s": steps * cfg.agent.utd / secs}


def run(task: str = "valve_pose_a", seeds=(4,), seed_batches=(0,), pixels: bool = True,
        image_size: int = 64, iterations: int = 3, preset: str = "small", log=print,
        on_entry=lambda e: None, envs_per_seed=(1,)) -> list[dict]:
    """One entry per (seed count, group size, envs a seed); every config is built
    (validated) before anything is compiled."""
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"iterations={iterations!r}: allowed an int >= 1")
    cfgs = [_config(preset, task, n, g, pixels, image_size, k)
            for n in seeds for g in dict.fromkeys(0 if g >= n else g for g in seed_batches)
            for k in dict.fromkeys(envs_per_seed)]
    entries = []
    for cfg in cfgs:
        e = {"task": task, "preset": preset, **measure(cfg, iterations)}
        what = (f"pixels {e['image_size']}x{e['image_size']}, {e['reward']}" if e["pixels"]
                else "state, ground truth")
        log(f"loop {task} ({what}) seeds={e['seeds']} seed_batch={e['seed_batch']} "
            f"envs_per_seed={e['envs_per_seed']}: "
            f"{e['env_steps_per_s']:,.0f} env steps/s ({e['env_steps_per_s_per_seed']:,.1f} a "
            f"seed, {e['loop_steps_per_s']:,.1f} loop steps/s; first two iterations "
            f"{e['first_seconds']:.0f} s)")
        entries.append(e)
        on_entry(e)
    return entries
