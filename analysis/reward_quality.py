"""Is a run's learned reward any good? Metrics of a VICE classifier against the ground truth.

`harness/checks/vice.py` (`reboot vice-check`) scores each seed's classifier on held-out
goal images and on random-action in-hand states labelled by ground-truth success; this
module turns those logits into, per seed:

- `heldout_goal_accuracy`: held-out goal images classified as goals (p > 0.5);
- `state_accuracy`: random states classified as their ground-truth label;
- `auc_states`: ROC AUC of the logit for ground-truth success among the random states
  (None without both classes); `auc_pooled` over held-out goals + random states;
- `spearman_reward_angle`: rank correlation of the reward with minus the angle error over
  the random states still in the palm (a useful shaped reward is positive);
- `reward_success` / `reward_failure`: mean log p(goal | obs) of each ground-truth class.
"""

from __future__ import annotations

import numpy as np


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


def seed_report(logits: np.ndarray, goal_logits: np.ndarray, states: dict) -> dict:
    """The metrics above for one classifier's logits on the states and held-out goals."""
    y = states["success"]
    reward = -np.logaddexp(0.0, -np.asarray(logits, np.float64))  # log sigmoid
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
