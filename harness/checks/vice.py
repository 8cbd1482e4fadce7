"""`reboot vice-check RUN_DIR`: a VICE run's classifiers against the ground truth.

What issue 5 asks to check when a pixel run does not learn: the classifier of every seed
(from the run's newest checkpoint) scores fresh goal images made by the appendix-E
procedure with a seed the run never used (held out), and in-hand states from random
actions, the distribution the replay buffer starts with, labelled by the task's
ground-truth success; `analysis.reward_quality` turns the logits into the metrics.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

import envs
from analysis.reward_quality import seed_report
from envs import batching, render, rollout
from envs.config import EnvConfig
from envs.env import CAMERAS
from harness import atomic

HELDOUT_SEED = 10_000  # goal images of a check come from seeds a run never uses


def random_states(task: str, n: int, image_size: int, seed: int, steps: int = 10,
                  render_method: str = EnvConfig.render_method) -> dict:
    """-> {camera images, "success", "angle_error", "in_palm"} after `steps` random-action
    control steps from `n` oracle resets. The physics runs without cameras and the last
    state is rendered once, as the pixel env renders its observation (the same call on the
    same model): a pixel env in the scan would render every step and compile the cameras
    into its body."""
    env = envs.make(task)

    def one(key):
        k0, k1 = jax.random.split(key)

        s, _ = rollout.rollout(env, rollout.random_actions(env, batched=False), env.reset(k0),
                               jax.random.split(k1, steps), batched=False)
        images = {c: render.render_camera(env.mjx_model, s.pipeline_state, c, image_size,
                                          image_size, method=render_method)[0]
                  for c in CAMERAS}
        return images, s.metrics["success"], s.metrics["angle_error"], s.metrics["in_palm"]

    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    images, success, angle, in_palm = batching.map_chunks(jax.jit(jax.vmap(one)), keys,
                                                          batching.max_batch(n))
    out = {c: np.asarray(images[c]) for c in CAMERAS}
    out.update(success=np.asarray(success) > 0.5, angle_error=np.asarray(angle),
               in_palm=np.asarray(in_palm) > 0.5)
    return out


def classifier_scores(logits_fn, vice_state, images: dict, chunk: int = 256) -> np.ndarray:
    """The classifier's logits of `images` ({camera: [N, ...]}), `chunk` at a time."""
    n = len(next(iter(images.values())))
    return np.concatenate([np.asarray(logits_fn(vice_state, {c: jnp.asarray(v[i:i + chunk])
                                                            for c, v in images.items()}))
                           for i in range(0, n, chunk)])


def check_run(run_dir, states: int = 256, goals: int = 100, seed: int = 1,
              log=print) -> dict:
    """Score every seed's classifier of a VICE run; writes RUN_DIR/reward_quality.json."""
    from envs import goals as goals_lib
    from harness import rundir

    for name, v in (("states", states), ("goals", goals)):
        if not (isinstance(v, int) and v >= 2):
            raise ValueError(f"{name}={v!r}: allowed an int >= 2")
    run_dir = pathlib.Path(run_dir)
    reward = ((run_dir / "config.yaml").exists()
              and rundir.load_config(run_dir).run.reward)  # checked before any restore
    if reward and reward != "vice":
        raise ValueError(f"run.reward={reward!r}: allowed 'vice' (a classifier to check)")
    run = rundir.restore(run_dir, need="a classifier")
    cfg, c, ln, chunk, carry = run.cfg, run.compiled, run.lanes, run.chunk, run.carry
    n_seeds = len(ln.seeds)
    size = cfg.run.image_size
    held = goals_lib.collect(cfg.task, goals, size, seed=HELDOUT_SEED + seed,
                             render_method=cfg.env_config.render_method,
                             finger_scale=cfg.run.goal_finger_scale)
    rs = random_states(cfg.task, states, size, seed=HELDOUT_SEED + seed,
                       render_method=cfg.env_config.render_method)
    logits_fn = jax.jit(c.programs.vice.logits)
    rows = []
    for s in range(n_seeds):
        vs = jax.tree.map(lambda x: jnp.asarray(x[s]), carry.vice)
        row = {"seed": int(ln.seeds[s]), "lane": ln.label[s], "chunk": int(chunk),
               **seed_report(classifier_scores(logits_fn, vs, {k: rs[k] for k in CAMERAS}),
                             classifier_scores(logits_fn, vs, {k: held[k] for k in CAMERAS}), rs)}
        rows.append(row)
        log(f"seed {row['seed']}: held-out goals {row['heldout_goal_accuracy']:.0%} as goals, "
            f"states {row['state_accuracy']:.0%} right, AUC states {row['auc_states']}, "
            f"Spearman(reward, -angle) {row['spearman_reward_angle']}")
    out = {"run_id": cfg.run_id, "task": cfg.task, "states": states, "goals": goals,
           "seed": seed, "states_success_rate": float(rs["success"].mean()),
           "heldout_goal_success_rate": float(held["success"].mean()), "per_seed": rows}
    path = run_dir / "reward_quality.json"
    atomic.write_text(path, json.dumps(out, indent=2) + "\n")
    log(f"ground truth: {out['states_success_rate']:.0%} of random states and "
        f"{out['heldout_goal_success_rate']:.0%} of held-out goal images succeed; wrote {path}")
    return out
