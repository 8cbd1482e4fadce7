"""Benchmarks: each writes one JSON file under analysis/benchmarks/ (card, date, versions).

physics    control steps/s of a random-action rollout at several batch sizes
render     env steps/s with physics and both cameras, at several batch and image sizes
stability  NaN resets over a long random-action rollout (physical sanity at scale)
expert     scripted pick-up success over many random starts per object
update     RLPD critic updates/s over vmapped seeds, its time split, pixel-agent memory
sac        our RLPD (UTD 1, 4) against Brax's SAC: env steps and seconds to a target return
peer       the same on MuJoCo Playground's CartpoleSwingup (optional extra `playground`)
resets     appendix F's reset success per object: BC pick-up (+ scripted roll) vs the expert
loop       env steps/s of the whole training iteration (Algorithm 1) over vmapped seeds
"""

from __future__ import annotations

import pathlib
import time

import jax
import numpy as np

import envs
from envs import batching, scene
from harness.bench import hlo_census
from harness.bench.record import DEFAULT_OUT, Record, env_record, timed
from envs.rollout import make_random_rollout


def physics(task: str = "valve_pose_a", sizes=(1024, 4096, 16384), steps: int = 100,
            out_dir=DEFAULT_OUT, log=print, **overrides) -> pathlib.Path:
    env = envs.make(task, **overrides)
    rec = Record(out_dir, f"physics-{task}", benchmark="physics", task=task, obs="state",
                 config=env_record(env), overrides=overrides)
    for n in sizes:
        t0 = time.perf_counter()
        fn = make_random_rollout(env, int(n), int(steps))
        out, secs = timed(fn, jax.random.PRNGKey(0))
        compile_s = time.perf_counter() - t0 - secs
        rate = n * steps / secs
        rec.add({"num_envs": int(n), "ctrl_steps": int(steps), "seconds": secs,
                 "ctrl_steps_per_s": rate, "physics_steps_per_s": rate * env.config.substeps,
                 "compile_and_first_run_s": compile_s, "nan_resets": int(out["nan_resets"])})
        log(f"physics {task} envs={n}: {rate:,.0f} ctrl steps/s "
            f"({rate * env.config.substeps:,.0f} physics steps/s), nan resets "
            f"{int(out['nan_resets'])}")
    return rec.save(complete=True)


def check_render_overrides(overrides: dict) -> None:
    for k in ("renderer", "render_batch", "pixels", "image_size"):
        if k in overrides:
            raise ValueError(f"--set {k}: chosen by the render benchmark itself (--renderer, "
                             "--sizes, --image-sizes); allowed: the physics overrides")


def render_bench(task: str = "valve_pose_a", sizes=(1024, 4096), image_sizes=(64, 128),
                 steps: int = 50, renderer: str = "jax", out_dir=DEFAULT_OUT, log=print,
                 **overrides) -> pathlib.Path:
    """Env steps/s with physics and both cameras rendered every control step, plus the
    cameras alone (same states, no physics) so the split is on record. `renderer="warp"`
    times MJX's Warp renderer (optional warp-lang) instead of the pure-JAX one."""
    from envs import render
    from envs.env import CAMERAS

    check_render_overrides(overrides)
    envs.make_config(renderer=renderer, **overrides)  # bad values fail before any work
    rec = Record(out_dir, f"render-{task}" + ("-warp" if renderer == "warp" else ""),
                 benchmark="render", task=task, renderer=renderer,
                 config=env_record(envs.make(task, **overrides)), overrides=overrides)
    for image_size in image_sizes:
        for n in sizes:
            kw = {"renderer": "warp", "render_batch": int(n)} if renderer == "warp" else {}
            env = envs.make(task, pixels=True, image_size=int(image_size), **kw, **overrides)
            fn = make_random_rollout(env, int(n), int(steps))
            _, secs = timed(fn, jax.random.PRNGKey(0))
            rate = n * steps / secs
            states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), n))
            m, s = env.mjx_model, int(image_size)

            @jax.jit
            def cameras(d):
                def one(di):
                    if renderer == "warp":
                        return [im[0] for im in env.warp_cameras(di).values()]
                    return [render.render_camera(m, di, c, s, s,
                                                 method=env.config.render_method)[0]
                            for c in CAMERAS]
                return jax.vmap(one)(d)

            compiled = cameras.lower(states.pipeline_state).compile()
            _, cam_secs = timed(compiled, states.pipeline_state)
            try:  # kernel launches of the two cameras over the batch (bench/hlo_census.py)
                cam_kernels = hlo_census.census(compiled.as_text())["kernels"]
            except ValueError:
                cam_kernels = None
            rec.add({"num_envs": int(n), "image_size": int(image_size), "cameras": 2,
                     "ctrl_steps": int(steps), "seconds": secs, "env_steps_per_s": rate,
                     "cameras_only_frames_per_s": n / cam_secs,
                     "cameras_kernels": cam_kernels})
            log(f"render {task} ({renderer}) envs={n} {image_size}x{image_size} x2 cameras: "
                f"{rate:,.0f} env steps/s (cameras alone {n / cam_secs:,.0f}/s)")
    return rec.save(complete=True)


def stability(tasks=("valve_pose_a",), num_envs: int = 256, steps: int = 10_000,
              chunk: int = 1000, out_dir=DEFAULT_OUT, log=print, **overrides) -> pathlib.Path:
    """NaN resets and ended episodes over `steps` random-action control steps of `num_envs`
    envs, per task. The envs are independent, so where one program may not vmap them all
    (the CPU, envs/batching.py) they run as equal groups with their own keys, one group's
    program after another: the same count of env trajectories, each `steps` long."""
    for name, v in (("envs", num_envs), ("steps", steps)):
        if int(v) < 1:
            raise ValueError(f"--{name} {v}: allowed an int >= 1")
    group = batching.max_batch(num_envs)
    groups = -(-num_envs // group)
    rec = Record(out_dir, "stability", benchmark="stability",
                 config=env_record(envs.make(tasks[0], **overrides)), overrides=overrides)
    for task in tasks:
        env = envs.make(task, **overrides)
        fn = make_random_rollout(env, group, chunk)
        entry = {"task": task, "num_envs": group * groups, "envs_per_program": group,
                 "ctrl_steps": 0, "nan_resets": 0, "episodes_ended": 0, "obs_finite": True,
                 "seconds": 0.0}
        rec.record["entries"].append(entry)  # updated after every chunk of `chunk` steps
        t0 = time.perf_counter()
        for i in range(max(1, steps // chunk)):
            for g in range(groups):
                out = jax.block_until_ready(fn(jax.random.fold_in(jax.random.PRNGKey(i), g)))
                entry["nan_resets"] += int(out["nan_resets"])
                entry["episodes_ended"] += int(out["episodes_ended"])
                entry["obs_finite"] &= bool(out["obs_finite"])
            entry["ctrl_steps"] += chunk
            entry["seconds"] = time.perf_counter() - t0
            rec.save()
        log(f"stability {task}: {entry['num_envs']} envs x {entry['ctrl_steps']} steps, nan "
            f"resets {entry['nan_resets']}, episodes ended {entry['episodes_ended']}")
    return rec.save(complete=True)


def expert(objects=("valve", "tpipe", "football"), starts: int = 100, out_dir=DEFAULT_OUT,
           log=print, **overrides) -> pathlib.Path:
    from envs.expert_rollout import evaluate_expert

    rec = Record(out_dir, "expert", benchmark="expert",
                 config=env_record(envs.make(f"pickup_{objects[0]}", **overrides)),
                 overrides=overrides)
    for obj in objects:
        rate, per_start = evaluate_expert(f"pickup_{obj}", starts, seed=0, **overrides)
        rec.add({"task": f"pickup_{obj}", "starts": starts, "success_rate": rate,
                 "failures": [int(i) for i in np.flatnonzero(~per_start)]})
        log(f"expert pickup_{obj}: success {rate:.2f} over {starts} random starts")
    return rec.save(complete=True)


def resets(objects=scene.OBJECTS, starts: int = 100, pixels: bool = False,
           image_size: int = 64, bc_steps: int = 10_000, out_dir=DEFAULT_OUT, log=print,
           **overrides) -> pathlib.Path:
    """Demos from the scripted expert in the paper's counts (160 valve, 30 each further
    object), the two BC policies, then per object the fraction of resets (pick-up + roll)
    that leave the object at rest in the palm: the p=0.8 mix, each policy alone, and the
    expert + roll on the same starts (paper, real robot: 0.61 / 0.67 / 0.37)."""
    from algos.bc import BCConfig
    from envs import demos as demos_lib
    from harness.loop import resets as resets_lib

    for name, v in (("bc_steps", bc_steps), ("starts", starts)):
        if not (isinstance(v, int) and v >= 1):  # checked before minutes of demo collection
            raise ValueError(f"{name}={v!r}: allowed an int >= 1")
    if not objects or set(objects) - set(scene.OBJECTS):
        raise ValueError(f"objects={list(objects)!r}: allowed a non-empty subset of "
                         f"{', '.join(scene.OBJECTS)}")
    cfg = BCConfig(steps=bc_steps)
    rec = Record(out_dir, "resets", benchmark="resets", pixels=pixels,
                 image_size=image_size if pixels else None, bc_steps=bc_steps,
                 config=env_record(envs.make(f"pickup_{objects[0]}", **overrides)),
                 overrides=overrides)
    t0 = time.perf_counter()
    demos = demos_lib.collect(pixels=pixels, image_size=image_size, seed=0, **overrides)
    rec.save(demos={o: int(v["actions"].shape[0]) for o, v in demos["objects"].items()},
             demo_seconds=time.perf_counter() - t0)
    res = resets_lib.evaluate_resets(demos, cfg, starts=starts, seed=0, objects=list(objects),
                                     chunk=starts, log=log)
    for obj, r in res.items():
        rec.add({"object": obj, "starts": starts, **r})
    return rec.save(complete=True)


def update(seeds=(1, 8, 32), kinds=("state", "pixels"), iters: int = 50, memory_seeds=(1, 8),
           out_dir=DEFAULT_OUT, log=print, convs=("lax",), dtypes=("float32",),
           split: bool = True, strides=(), profile: bool = False,
           memory_execute: bool = True, seed_batches=(), encoders=("conv",),
           ensemble_inputs=("shared",)) -> pathlib.Path:
    """`convs` x `dtypes` x `strides`: the pixel agent's conv-encoder variants
    (conv.Conv; `strides` are per-layer tuples, `()` keeps the config's own), timed
    when `encoders` holds "conv"; "mobilenet" adds MobileNetV3-Small (the paper's).
    `seed_batches`: also time each seed count as groups of that many vmapped seeds run
    in turn (all seeds vmapped is always timed)."""
    from algos.encoders import COMPUTE_DTYPES, CONV_IMPLS, ENCODERS
    from algos.networks import ENSEMBLE_INPUTS
    from algos.rlpd import RLPDConfig
    from harness.bench import update as bench_update

    for name, vals, allowed in (("conv", convs, CONV_IMPLS),
                                ("encoder-dtype", dtypes, tuple(COMPUTE_DTYPES)),
                                ("encoder", encoders, tuple(sorted(ENCODERS))),
                                ("ensemble-input", ensemble_inputs, ENSEMBLE_INPUTS)):
        bad = [v for v in vals if v not in allowed]
        if bad or not vals:
            raise ValueError(f"--{name} {' '.join(bad)}: allowed {', '.join(allowed)}")
    variants = tuple((("conv", c), ("dtype", d)) + ((("strides", tuple(st)),) if st else ())
                     for c in convs for d in dtypes for st in (tuple(strides) or ((),))
                     if "conv" in encoders)
    variants += tuple((("encoder", e),) for e in encoders if e != "conv")
    for v in variants:  # every variant is checked before anything is measured
        try:
            kw = dict(v)
            RLPDConfig(encoder=kw.pop("encoder", "conv"), encoder_kwargs=tuple(kw.items()))
        except ValueError as e:
            raise ValueError(f"--encoder-strides: {e}") from None
    if any(g < 1 for g in seed_batches):
        raise ValueError(f"--seed-batch {' '.join(map(str, seed_batches))}: each must be >= 1")
    for name, vals in (("seeds", seeds), ("memory-seeds", memory_seeds), ("steps", (iters,))):
        if any(int(v) < 1 for v in vals):
            raise ValueError(f"--{name} {' '.join(map(str, vals))}: allowed ints >= 1")
    rec = Record(out_dir, "update", benchmark="update", memory=[])
    result = bench_update.run(tuple(seeds), tuple(kinds), iters, tuple(memory_seeds), log=log,
                              on_entry=rec.add, on_memory=lambda m: rec.save(memory=m),
                              pixel_variants=variants, split=split, profile=profile,
                              memory_execute=memory_execute,
                              seed_batches=(None,) + tuple(seed_batches),
                              ensemble_inputs=tuple(ensemble_inputs))
    return rec.save(complete=True, config=result["config"])


def sac(task: str = "valve_pose_a", total: int = 30_000, eval_every: int = 3_000,
        seeds: int = 2, target_return: float | None = None, out_dir=DEFAULT_OUT,
        log=print) -> pathlib.Path:
    from harness.bench import sac as bench_sac

    result = bench_sac.compare(task, total, eval_every, seeds, target_return, log=log)
    rec = Record(out_dir, f"sac-{task}", benchmark="sac", task=task,
                 target_return=result["target_return"], eval_every=eval_every)
    rec.record["entries"] = result["entries"]
    return rec.save(complete=True)


def peer(env_name: str = "CartpoleSwingup", total: int = 100_000, eval_every: int = 10_000,
         seeds: int = 2, eval_episodes: int = 32, episode_length: int | None = None,
         learners=("rlpd_utd1", "brax_sac", "rlpd_utd4"), target_return: float = 750.0,
         out_dir=DEFAULT_OUT, log=print) -> pathlib.Path:
    from harness.bench import peer as bench_peer

    return bench_peer.measure(env_name, total, eval_every, seeds, eval_episodes,
                              episode_length, learners, target_return, out_dir, log=log)


def loop(task: str = "valve_pose_a", seeds=(4,), seed_batches=(0,), pixels: bool = True,
         image_size: int = 64, iterations: int = 3, preset: str = "small",
         out_dir=DEFAULT_OUT, log=print, envs_per_seed=(1,),
         memory: bool = False, auto_resets=(False,), sets: dict | None = None) -> pathlib.Path:
    """`memory`: instead of timing, XLA's account of the iteration with 200K + 60K buffer
    slots at each seed count, from shapes (`bench_loop.run_memory`; the last seed group
    size, the first envs-per-seed and auto-reset values). `sets`: config overrides of the
    timed runs (not of `memory`, which refuses them)."""
    from harness.bench import loop as bench_loop

    if memory and sets:
        raise ValueError("--set: allowed only when timing (not with --memory)")
    rec = Record(out_dir, f"loop-{task}", benchmark="loop", task=task, preset=preset)
    if memory:
        bench_loop.run_memory(task, tuple(seeds), pixels, image_size, preset,
                              seed_batches[-1] if seed_batches else 0, envs_per_seed[0],
                              log=log, on_entry=rec.add, auto_reset=auto_resets[0])
        return rec.save(complete=True)
    bench_loop.run(task, tuple(seeds), tuple(seed_batches), pixels, image_size, iterations,
                   preset, log=log, on_entry=rec.add, envs_per_seed=tuple(envs_per_seed),
                   auto_resets=tuple(auto_resets), sets=sets)
    return rec.save(complete=True)
