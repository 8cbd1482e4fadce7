"""`reboot bench loop`: env steps/s of the whole REBOOT iteration (Algorithm 1), the number
that says how long a run takes.

Why: the update and render benchmarks time pieces; a training run pays for them together,
plus the env step at a few envs (one per seed), the acting forward pass, the replay writes
and, with VICE, the relabelling and the classifier step. This times the compiled training
iteration itself (`lanes.compiled`, the program `reboot train` runs) on oracle resets, with
goal images of the right shape but no content (only the time is measured), after one
warm-up episode per seed so the learning steps sample a filled buffer.

Env steps are the in-hand steps the seeds actually took (episodes that end early in a
drop count their live steps only); `loop_steps` are the episode loop's trips (the longest
episode of each iteration: every seed waits for it). With `run.auto_reset` every env steps
every trip (an ended episode is reset at once), so env steps = trips x envs.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from harness import config as config_lib


def _config(preset: str, task: str, seeds: int, seed_batch: int, pixels: bool,
            image_size: int, envs_per_seed: int = 1, auto_reset: bool = False,
            extra: dict | None = None) -> config_lib.TrainConfig:
    """The timed run's config; `extra`: config overrides applied last (`--set`)."""
    sets = {"run.seeds": seeds, "run.seed_batch": seed_batch, "run.pixels": pixels,
            "run.envs_per_seed": envs_per_seed, "run.auto_reset": auto_reset}
    if pixels:
        sets["run.image_size"] = image_size
    else:
        sets.update({"run.reward": "ground_truth", "env.privileged": True})
    return config_lib.build(preset, task, {**sets, **(extra or {})})


def measure(cfg: config_lib.TrainConfig, iterations: int) -> dict:
    """Time `iterations` learning iterations of `cfg`'s compiled program (after a warm-up
    episode and one compiling iteration)."""
    from harness import lanes as lanes_lib

    r = cfg.run
    c = lanes_lib.compiled(cfg, max(r.prior_capacity, 4))
    prior = c.programs.prior.init()
    s = r.image_size
    goals = ({cam: jnp.zeros((r.goal_images, s, s, 3), jnp.uint8) for cam in ("overhead", "palm")}
             if r.reward == "vice" else {})
    carry = lanes_lib.initial_carry(c, cfg)
    n = int(carry.key.shape[0])
    use_prior, until = jnp.zeros((n,), jnp.int32), jnp.full((n,), 2**30, jnp.int32)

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
            "auto_reset": r.auto_reset, "pixels": r.pixels,
            "image_size": r.image_size if r.pixels else None, "reward": r.reward,
            "utd": cfg.agent.utd, "batch_size": cfg.agent.batch_size,
            "iterations": iterations, "env_steps": steps, "loop_steps": trips,
            "seconds": secs, "first_seconds": compile_s,
            "env_steps_per_s": steps / secs, "env_steps_per_s_per_seed": steps / secs / n,
            "loop_steps_per_s": trips / secs,
            "critic_updates_per_s": steps * cfg.agent.utd / secs}


# the allocator's pool on an 80 GB H100 with XLA's default preallocation fraction (0.75),
# as the card reported it (bench update, 2026-12-15): what "fits" is counted against
H100_DEFAULT_POOL_BYTES = 63_771_674_624
MEMORY_BUFFERS = {"run.online_capacity": 200_000, "run.prior_capacity": 60_000}


def memory(cfg: config_lib.TrainConfig) -> dict:
    """XLA's account of the compiled training iteration (the program `reboot train` runs,
    carry donated), from shapes only: nothing is allocated, so any machine can ask what a
    card would need. The prior ring is one for all seeds (unbatched); the online rings, agents
    and classifiers are per seed."""
    from harness import lanes as lanes_lib
    from harness.bench.update import program_bytes

    r = cfg.run
    n = config_lib.lane_count(cfg)
    c = lanes_lib.compiled(cfg, max(r.prior_capacity, 4))
    args = lanes_lib.iteration_inputs(c.programs, cfg)
    carry, prior = args[:2]
    ma = c.iteration.lower(*args).compile().memory_analysis()
    nbytes = lambda tree: int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))
    e = {"kind": "memory", "seeds": n, "seed_batch": r.seed_batch or n,
         "envs_per_seed": r.envs_per_seed, "auto_reset": r.auto_reset, "pixels": r.pixels,
         "image_size": r.image_size if r.pixels else None, "reward": r.reward,
         "online_capacity": r.online_capacity, "prior_capacity": r.prior_capacity,
         "carry_bytes": nbytes(carry), "online_bytes": nbytes(carry.online),
         "prior_bytes": nbytes(prior)}
    if ma is not None:
        e.update({f"program_{k}_bytes": int(getattr(ma, f"{k}_size_in_bytes"))
                  for k in ("argument", "output", "alias", "temp")})
        e["program_bytes"] = program_bytes(e)
    return e


def fit(a: dict, b: dict, pool: int = H100_DEFAULT_POOL_BYTES) -> dict:
    """Bytes per extra seed between two memory entries and how many seeds `pool` holds."""
    per = (b["program_bytes"] - a["program_bytes"]) / (b["seeds"] - a["seeds"])
    fixed = a["program_bytes"] - per * a["seeds"]
    return {"kind": "memory_fit", "bytes_per_seed": per, "fixed_bytes": fixed,
            "pool_bytes": pool, "seeds_that_fit": int((pool - fixed) // per) if per > 0 else None}


def run_memory(task: str = "valve_pose_a", seeds=(1, 8), pixels: bool = True,
               image_size: int = 64, preset: str = "small", seed_batch: int = 0,
               envs_per_seed: int = 1, log=print, on_entry=lambda e: None,
               auto_reset: bool = False) -> list[dict]:
    """Memory entries of the training iteration with the issue's buffers (200K online +
    60K prior slots) at each seed count, then the per-seed fit."""
    cfgs = [config_lib.override(_config(preset, task, n, seed_batch, pixels, image_size,
                                        envs_per_seed, auto_reset), MEMORY_BUFFERS)
            for n in seeds]
    entries = []
    for cfg in cfgs:
        e = {"task": task, "preset": preset, **memory(cfg)}
        log(f"loop memory seeds={e['seeds']}: XLA's account "
            f"{e.get('program_bytes', 0) / 2**30:.2f} GiB (scratch "
            f"{e.get('program_temp_bytes', 0) / 2**30:.2f} GiB; online rings "
            f"{e['online_bytes'] / 2**30:.2f} GiB, prior ring {e['prior_bytes'] / 2**30:.2f} GiB)")
        entries.append(e)
        on_entry(e)
    if len(entries) >= 2 and all("program_bytes" in e for e in entries):
        f = fit(entries[0], entries[-1])
        log(f"loop memory: {f['bytes_per_seed'] / 2**30:.2f} GiB a seed, "
            f"{f['seeds_that_fit']} fit in {f['pool_bytes'] / 2**30:.1f} GiB")
        entries.append(f)
        on_entry(f)
    return entries


def run(task: str = "valve_pose_a", seeds=(4,), seed_batches=(0,), pixels: bool = True,
        image_size: int = 64, iterations: int = 3, preset: str = "small", log=print,
        on_entry=lambda e: None, envs_per_seed=(1,), auto_resets=(False,),
        sets: dict | None = None) -> list[dict]:
    """One entry per (seed count, group size, envs a seed, auto-reset); every config is
    built (validated) before anything is compiled. `sets`: config overrides for every
    config (SECTION.KEY: value), recorded in each entry."""
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"iterations={iterations!r}: allowed an int >= 1")
    cfgs = [_config(preset, task, n, g, pixels, image_size, k, a, sets)
            for n in seeds for g in dict.fromkeys(0 if g >= n else g for g in seed_batches)
            for k in dict.fromkeys(envs_per_seed) for a in dict.fromkeys(auto_resets)]
    entries = []
    for cfg in cfgs:
        e = {"task": task, "preset": preset, **measure(cfg, iterations),
             **({"set": dict(sets)} if sets else {})}
        what = (f"pixels {e['image_size']}x{e['image_size']}, {e['reward']}" if e["pixels"]
                else "state, ground truth")
        log(f"loop {task} ({what}) seeds={e['seeds']} seed_batch={e['seed_batch']} "
            f"envs_per_seed={e['envs_per_seed']} auto_reset={e['auto_reset']}: "
            f"{e['env_steps_per_s']:,.0f} env steps/s ({e['env_steps_per_s_per_seed']:,.1f} a "
            f"seed, {e['loop_steps_per_s']:,.1f} loop steps/s; first two iterations "
            f"{e['first_seconds']:.0f} s)")
        entries.append(e)
        on_entry(e)
    return entries
