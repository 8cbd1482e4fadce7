"""Is a run's learned reward any good? Its VICE classifiers against the ground truth.

What issue 5 asks to check when a pixel run does not learn: the classifier of every seed
(from the run's newest checkpoint) scores fresh goal images made by the appendix-E
procedure with a seed the run never used (held out), and in-hand states from random
actions, the distribution the replay buffer starts with, labelled by the task's
ground-truth success. Reported per seed:

- `heldout_goal_accuracy`: held-out goal images classified as goals (p > 0.5);
- `state_accuracy`: random states classified as their ground-truth label;
- `auc_states`: ROC AUC of the logit for ground-truth success among the random states
  (None without both classes); `auc_pooled` over held-out goals + random states;
- `spearman_reward_angle`: rank correlation of the reward with minus the angle error over
  the random states still in the palm (a useful shaped reward is positive);
- `reward_success` / `reward_failure`: mean log p(goal | obs) of each ground-truth class.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import batching
from envs.env import CAMERAS

HELDOUT_SEED = 10_000  # goal images of a check come from seeds a run never uses


def roc_auc(scores, labels) -> float | None:
    """Probability that a positive outscores a negative (ties count half); None when one
    class is missing."""
    s, y = np.asarray(scores, np.float64), np.asarray(labels, bool)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return None
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def _ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    for v in np.unique(x):  # ties share their mean rank
        tie = x == v
        ranks[tie] = ranks[tie].mean()
    return ranks


def spearman(x, y) -> float | None:
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 3 or np.all(x == x[0]) or np.all(y == y[0]):
        return None
    return float(np.corrcoef(_ranks(x), _ranks(y))[0, 1])


def random_states(task: str, n: int, image_size: int, seed: int, steps: int = 10) -> dict:
    """-> {camera images, "success", "angle_error", "in_palm"} after `steps` random-action
    control steps from `n` oracle resets."""
    env = envs.make(task, pixels=True, image_size=image_size)

    def one(key):
        k0, k1 = jax.random.split(key)

        def step(s, k):
            a = jax.random.uniform(k, (env.action_size,), minval=-1.0, maxval=1.0)
            return env.step(s, a), None

        s, _ = jax.lax.scan(step, env.reset(k0), jax.random.split(k1, steps))
        return ({c: s.obs[c] for c in CAMERAS}, s.metrics["success"], s.metrics["angle_error"],
                s.metrics["in_palm"])

    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    images, success, angle, in_palm = batching.map_chunks(jax.jit(jax.vmap(one)), keys,
                                                          batching.max_batch(n))
    out = {c: np.asarray(images[c]) for c in CAMERAS}
    out.update(success=np.asarray(success) > 0.5, angle_error=np.asarray(angle),
               in_palm=np.asarray(in_palm) > 0.5)
    return out


def _scores(logits_fn, vice_state, images: dict, chunk: int = 256) -> np.ndarray:
    n = len(next(iter(images.values())))
    return np.concatenate([np.asarray(logits_fn(vice_state, {c: jnp.asarray(v[i:i + chunk])
                                                            for c, v in images.items()}))
                           for i in range(0, n, chunk)])


def seed_report(logits: np.ndarray, goal_logits: np.ndarray, states: dict) -> dict:
    """The metrics above for one classifier's logits on the states and held-out goals."""
    y = states["success"]
    reward = np.asarray(jax.nn.log_sigmoid(jnp.asarray(logits)))
    keep = states["in_palm"]
    return {
        "heldout_goal_accuracy": float(np.mean(goal_logits > 0)),
        "state_accuracy": float(np.mean((logits > 0) == y)),
        "auc_states": roc_auc(logits, y),
        "auc_pooled": roc_auc(np.concatenate([goal_logits, logits]),
                              np.concatenate([np.ones(len(goal_logits), bool), y])),
        "spearman_reward_angle": spearman(reward[keep], -states["angle_error"][keep]),
        "reward_success": float(reward[y].mean()) if y.any() else None,
        "reward_failure": float(reward[~y].mean()) if (~y).any() else None,
    }


def check_run(run_dir, states: int = 256, goals: int = 100, seed: int = 1,
              log=print) -> dict:
    """Score every seed's classifier of a VICE run; writes RUN_DIR/reward_quality.json."""
    from envs import goals as goals_lib
    from harness import checkpoint, train

    run_dir = pathlib.Path(run_dir)
    if not (run_dir / "config.yaml").exists():
        raise FileNotFoundError(f"{run_dir}: no config.yaml (not a run directory)")
    cfg = train.load_config(run_dir)
    if cfg.run.reward != "vice":
        raise ValueError(f"run.reward={cfg.run.reward!r}: allowed 'vice' (a classifier to "
                         "check)")
    for name, v in (("states", states), ("goals", goals)):
        if not (isinstance(v, int) and v >= 2):
            raise ValueError(f"{name}={v!r}: allowed an int >= 2")
    # the carry holds no prior ring, so any capacity restores it; the run's own shares the
    # compiled programs within a process
    c = train.compiled(cfg, max(cfg.run.prior_capacity, 4))
    n_seeds = cfg.run.seeds + cfg.run.scratch_seeds
    like = c.init(jax.vmap(jax.random.PRNGKey)(jnp.arange(n_seeds)))
    chunk, carry, _ = checkpoint.restore(run_dir, like)
    size = cfg.run.image_size
    held = goals_lib.collect(cfg.task, goals, size, seed=HELDOUT_SEED + seed)
    rs = random_states(cfg.task, states, size, seed=HELDOUT_SEED + seed)
    logits_fn = jax.jit(c.programs.vice.logits)
    rows = []
    for s in range(n_seeds):
        vs = jax.tree.map(lambda x: jnp.asarray(x[s]), carry.vice)
        row = {"seed": int(cfg.run.seed + s), "chunk": int(chunk),
               **seed_report(_scores(logits_fn, vs, {k: rs[k] for k in CAMERAS}),
                             _scores(logits_fn, vs, {k: held[k] for k in CAMERAS}), rs)}
        rows.append(row)
        log(f"seed {row['seed']}: held-out goals {row['heldout_goal_accuracy']:.0%} as goals, "
            f"states {row['state_accuracy']:.0%} right, AUC states {row['auc_states']}, "
            f"Spearman(reward, -angle) {row['spearman_reward_angle']}")
    out = {"run_id": cfg.run_id, "task": cfg.task, "states": states, "goals": goals,
           "seed": seed, "states_success_rate": float(rs["success"].mean()),
           "heldout_goal_success_rate": float(held["success"].mean()), "per_seed": rows}
    path = run_dir / "reward_quality.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(path)
    log(f"ground truth: {out['states_success_rate']:.0%} of random states and "
        f"{out['heldout_goal_success_rate']:.0%} of held-out goal images succeed; wrote {path}")
    return out
