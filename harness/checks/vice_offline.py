"""`reboot vice-offline`: train a task's VICE classifier before any RL and score it on
held-out states (issue 40, stage 1: is the reward any good before a policy leans on it?).

- Positives: the task's goal images by appendix E's procedure (`envs.goals.collect`, seed
  `seed`); held-out goals from a seed no run uses (`vice.HELDOUT_SEED + seed`).
- Negatives: the observations of a finished pixel run's replay (`RUN_DIR/buffer-seed*.npz`,
  valid slots), e.g. a ground-truth run's. Each slot keeps the object's orientation and
  in-palm flag (`prior.OBJECT_FIELD`), so its angle error and ground-truth success are known.
  Slots are cut into blocks of `block` consecutive steps of one ring row and whole blocks
  are held out (neighbouring frames are near copies: a random slot split would score the
  classifier on its training images). Without a run: in-hand states after random actions
  (`vice.random_states`, the distribution a replay starts with), one seed to train on and
  another held out.
- Training: `algos.vice.make_vice` with the config's `vice` section (the encoder, DrQ
  shifts, mixup, label smoothing and gradient penalty a run uses), `steps` updates, each on
  B goals and B negatives drawn with replacement, as the loop's classifier step does.
- Scores (`analysis.reward_quality.seed_report` on the held-out goals and states): the
  headline `auc_pooled` (held-out goals and successful states positive, the other states
  negative) and `spearman_reward_angle` (reward vs minus the angle error over held-out
  states in the palm), against `TARGETS`; `auc_goals_vs_states` (held-out goals vs every
  held-out state) besides.
"""

from __future__ import annotations

import math
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from algos.vice import VICEConfig, make_vice, sample_goals
from analysis.reward_quality import roc_auc, seed_report
from envs.env import CAMERAS
from harness.checks.vice import HELDOUT_SEED, classifier_scores, random_states

TARGETS = {"auc_pooled": 0.9, "spearman_reward_angle": 0.5}  # issue 40
MAX_CHUNK = 100  # classifier steps a jitted scan; progress is logged after each


def buffer_states(paths, task: str, block: int) -> dict:
    """Saved replay rings (`prior.save_source` files) -> their valid slots in chronological
    order: {camera images, "angle_error", "in_palm", "success", "group"}; `group` numbers
    blocks of `block` consecutive slots of one ring (unique over the files)."""
    from harness.prior import OBJECT_FIELD, chronological

    parts, first_group = [], 0
    for path in paths:
        with np.load(path) as f:
            if OBJECT_FIELD not in f.files:
                raise ValueError(f"{path}: no {OBJECT_FIELD!r} field (object states); "
                                 "saved by an older harness")
            order = chronological({"valid": f["valid"], "ptr": f["ptr"]})
            keep = order[f["valid"][order]]
            part = {c: f[f"obs/{c}"][keep] for c in CAMERAS}
            obj = f[OBJECT_FIELD][keep][:, :5]  # the object before the step: the obs' state
        part["angle_error"] = np.asarray(envs.angle_error_deg(task, obj[:, :4]), np.float64)
        part["in_palm"] = obj[:, 4] > 0.5
        part["group"] = first_group + np.arange(len(keep)) // block
        first_group = int(part["group"].max(initial=first_group - 1)) + 1
        parts.append(part)
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    out["success"] = (out["angle_error"] <= envs.tasks.SUCCESS_DEG) & out["in_palm"]
    return out


def split_groups(groups: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """-> bool mask of the rows held out: a random `fraction` of the groups (at least one,
    and at least one left to train on)."""
    ids = np.unique(groups)
    if len(ids) < 2:
        raise ValueError(f"{len(ids)} block(s) of states: need >= 2 to hold some out "
                         "(a smaller --block or a longer run)")
    n = min(max(1, round(fraction * len(ids))), len(ids) - 1)
    held = np.random.default_rng(seed).permutation(ids)[:n]
    return np.isin(groups, held)


def take(d: dict, rows) -> dict:
    return {k: v[rows] for k, v in d.items()}


def _chunk(steps: int) -> int:
    """The largest divisor of `steps` up to MAX_CHUNK: one scan length compiles once."""
    return max(d for d in range(1, min(steps, MAX_CHUNK) + 1) if steps % d == 0)


def make_train(vice, batch_size: int, steps: int):
    """-> jitted (state, goals, negatives, key) -> (state, metrics of each step): `steps`
    classifier updates on B goals + B negatives drawn with replacement (the image sets are
    arguments, not constants of the program)."""
    def train(state, goals, negatives, key):
        def one(s, k):
            kg, kn, ku = jax.random.split(k, 3)
            return vice.update(s, sample_goals(goals, kg, batch_size),
                               sample_goals(negatives, kn, batch_size), ku)
        return jax.lax.scan(one, state, jax.random.split(key, steps))
    return jax.jit(train)


def train_and_score(vice_cfg: VICEConfig, goals: dict, negatives: dict, held_goals: dict,
                    held_states: dict, steps: int, seed: int = 0, log=print) -> dict:
    """Train a fresh classifier on `goals` vs `negatives` ({camera: uint8 [N, S, S, 3]})
    and score it on `held_goals` and `held_states` (cameras + "success", "angle_error",
    "in_palm"). -> the scores, the training curve and the wall times."""
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps={steps!r}: allowed an int >= 1")
    cams = CAMERAS if vice_cfg.cameras is None else tuple(vice_cfg.cameras)
    spec = {c: jax.ShapeDtypeStruct(goals[c].shape[1:], jnp.uint8) for c in cams}
    vice = make_vice(vice_cfg, spec)
    chunk = _chunk(steps)
    train = make_train(vice, vice_cfg.batch_size, chunk)
    key_init, key = jax.random.split(jax.random.PRNGKey(seed))
    state = vice.init(key_init)
    g = {c: jnp.asarray(goals[c]) for c in cams}
    n = {c: jnp.asarray(negatives[c]) for c in cams}
    curve, t0 = [], time.perf_counter()
    for i in range(steps // chunk):
        state, m = train(state, g, n, jax.random.fold_in(key, i))
        row = {"step": (i + 1) * chunk, **{k: float(np.mean(m[k])) for k in
                                           ("loss", "bce", "grad_penalty", "accuracy",
                                            "p_goal_pos", "p_goal_neg")}}
        curve.append(row)
        if i == 0 or (i + 1) * chunk % max(chunk, steps // 10) == 0 or i + 1 == steps // chunk:
            log(f"step {row['step']}/{steps}: loss {row['loss']:.3f} (bce {row['bce']:.3f}, "
                f"penalty {row['grad_penalty']:.3f}), train accuracy {row['accuracy']:.0%}, "
                f"p(goal) goals {row['p_goal_pos']:.2f} negatives {row['p_goal_neg']:.2f} "
                f"[{time.perf_counter() - t0:.0f} s]")
    train_s = time.perf_counter() - t0
    report = score(jax.jit(vice.logits), state, held_goals, held_states, cams)
    return {"scores": report, "curve": curve, "train_seconds": train_s, "cameras": list(cams)}


def score(logits_fn, state, held_goals: dict, held_states: dict, cams) -> dict:
    """`seed_report` of `logits_fn(state, obs)` on the held-out goals and states, and
    `auc_goals_vs_states`: held-out goals positive, every held-out state negative."""
    s_logits = classifier_scores(logits_fn, state, {c: held_states[c] for c in cams})
    g_logits = classifier_scores(logits_fn, state, {c: held_goals[c] for c in cams})
    report = seed_report(s_logits, g_logits, held_states)
    report["auc_goals_vs_states"] = roc_auc(
        np.concatenate([g_logits, s_logits]),
        np.concatenate([np.ones(len(g_logits), bool), np.zeros(len(s_logits), bool)]))
    return report


def meets(scores: dict) -> dict:
    """{metric: whether it reaches its TARGETS level} (a missing metric does not)."""
    return {k: scores.get(k) is not None and scores[k] >= v for k, v in TARGETS.items()}


def run_buffers(run_dir) -> tuple[list[pathlib.Path], object]:
    """A finished pixel RUN_DIR -> (its buffer files, its config)."""
    from harness import rundir

    run_dir = pathlib.Path(run_dir)
    files = sorted(run_dir.glob("buffer-seed*.npz"))
    if not (run_dir / "config.yaml").exists() or not files:
        raise FileNotFoundError(f"--run {run_dir}: not a finished run directory (needs "
                                "config.yaml and buffer-seed*.npz)")
    cfg = rundir.load_config(run_dir)
    if not cfg.run.pixels:
        raise ValueError(f"--run {run_dir}: run.pixels=False; allowed: a pixel run (its "
                         "replay holds the camera images)")
    return files, cfg


def check(cfg, run_dir=None, steps: int = 1000, goals: int | None = None,
          heldout_goals: int = 100, states: int = 1024, heldout_fraction: float = 0.25,
          block: int = 50, seed: int = 0, log=print) -> dict:
    """The offline check of `cfg` (a TrainConfig: task, run.image_size, run.goal_images,
    the `vice` section). Negatives from `run_dir`'s replay, else `states` random-action
    states (and as many held out). -> the JSON record."""
    for name, v, low in (("steps", steps, 1), ("goals", goals, 1), ("block", block, 1),
                         ("heldout_goals", heldout_goals, 2), ("states", states, 2)):
        if not (v is None and name == "goals") and not (isinstance(v, int) and v >= low):
            raise ValueError(f"{name}={v!r}: allowed an int >= {low}")
    if not 0.0 < heldout_fraction < 1.0:
        raise ValueError(f"heldout_fraction={heldout_fraction!r}: allowed in (0, 1)")
    task, size = cfg.task, cfg.run.image_size
    goals = cfg.run.goal_images if goals is None else goals
    method = cfg.env_config.render_method
    source = {"kind": "random_actions", "seed": HELDOUT_SEED + seed + 1}
    if run_dir is not None:
        files, run_cfg = run_buffers(run_dir)
        if run_cfg.task != task or run_cfg.run.image_size != size:
            raise ValueError(f"--run {run_dir}: task {run_cfg.task}, image_size "
                             f"{run_cfg.run.image_size}; this check: {task}, {size} (pass "
                             f"--task {run_cfg.task} --size {run_cfg.run.image_size})")
    t0 = time.perf_counter()
    if run_dir is not None:
        all_states = buffer_states(files, task, block)
        held = split_groups(all_states["group"], heldout_fraction, seed)
        train_states, held_states = take(all_states, ~held), take(all_states, held)
        source = {"kind": "replay", "run": str(run_dir), "run_id": run_cfg.run_id,
                  "reward": run_cfg.run.reward, "files": [p.name for p in files],
                  "block": block, "heldout_fraction": heldout_fraction}
    else:
        train_states = random_states(task, states, size, seed=HELDOUT_SEED + seed + 1,
                                     render_method=method)
        held_states = random_states(task, states, size, seed=HELDOUT_SEED + seed,
                                    render_method=method)
    from envs import goals as goals_lib
    scale = cfg.run.goal_finger_scale
    train_goals = goals_lib.collect(task, goals, size, seed=seed, render_method=method,
                                    finger_scale=scale)
    held_goals = goals_lib.collect(task, heldout_goals, size, seed=HELDOUT_SEED + seed,
                                   render_method=method, finger_scale=scale)
    data_s = time.perf_counter() - t0
    log(f"data: {goals} goal images, {len(train_states['success'])} negatives to train on; "
        f"held out {heldout_goals} goals and {len(held_states['success'])} states "
        f"({held_states['success'].mean():.0%} successful, "
        f"{held_states['in_palm'].mean():.0%} in the palm) [{data_s:.0f} s]")
    out = train_and_score(cfg.vice, train_goals, train_states, held_goals, held_states,
                          steps, seed, log)
    sc = out["scores"]
    log(f"held out: AUC {_fmt(sc['auc_pooled'])} (goals vs states "
        f"{_fmt(sc['auc_goals_vs_states'])}, among states {_fmt(sc['auc_states'])}), "
        f"Spearman(reward, -angle) {_fmt(sc['spearman_reward_angle'])}; targets "
        f"{', '.join(f'{k} >= {v}' for k, v in TARGETS.items())}")
    from harness.provenance import environment
    return {"check": "vice-offline", "task": task, "image_size": size, "steps": steps,
            "batch_size": cfg.vice.batch_size, "goals": goals, "heldout_goals": heldout_goals,
            "train_states": int(len(train_states["success"])),
            "heldout_states": int(len(held_states["success"])), "seed": seed,
            "negatives": source, "vice": cfg.to_dict()["vice"], **sc,
            "targets": TARGETS, "meets_targets": meets(sc),
            "train_goal_success_rate": float(train_goals["success"].mean()),
            "heldout_goal_success_rate": float(held_goals["success"].mean()),
            "heldout_state_success_rate": float(held_states["success"].mean()),
            "data_seconds": data_s, "train_seconds": out["train_seconds"],
            "cameras": out["cameras"], "curve": out["curve"], "env": environment()}


def _fmt(x) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3f}"
