"""The reward-quality metrics of `reboot vice-check` against hand-derived values."""

import numpy as np

from analysis import reward_quality as rq


def test_roc_auc_hand_values():
    # pairs (pos, neg): (0.35 > 0.1), (0.35 < 0.4), (0.8 > both) -> 3 of 4
    assert rq.roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == 0.75
    assert rq.roc_auc([1.0, 1.0], [1, 0]) == 0.5  # a tie counts half
    assert rq.roc_auc([0.2, 0.3], [1, 1]) is None  # one class only


def test_spearman_hand_values():
    # ranks (0,1,2,3) vs (0,2,1,3): d^2 = 0+1+1+0, rho = 1 - 6*2/(4*15) = 0.8
    assert abs(rq.spearman([1, 2, 3, 4], [1, 3, 2, 4]) - 0.8) < 1e-12
    assert abs(rq.spearman([1, 2, 3], [30, 20, 10]) + 1.0) < 1e-12
    assert rq.spearman([1, 1, 1], [1, 2, 3]) is None


def test_seed_report_of_a_perfect_and_an_inverted_classifier():
    states = {"success": np.array([True, False, False, True]),
              "angle_error": np.array([1.0, 50.0, 90.0, 3.0]),
              "in_palm": np.array([True, True, True, False])}
    good = np.array([5.0, -2.0, -5.0, 4.0])  # scores fall as the angle error grows
    r = rq.seed_report(good, np.array([3.0, 6.0]), states)
    assert r["heldout_goal_accuracy"] == 1.0 and r["state_accuracy"] == 1.0
    assert r["auc_states"] == 1.0 and r["auc_pooled"] == 1.0
    assert abs(r["spearman_reward_angle"] - 1.0) < 1e-12  # over the 3 in-palm states
    assert r["reward_success"] > r["reward_failure"]
    bad = rq.seed_report(-good, np.array([-3.0, 6.0]), states)
    assert bad["heldout_goal_accuracy"] == 0.5 and bad["state_accuracy"] == 0.0
    assert bad["auc_states"] == 0.0 and abs(bad["spearman_reward_angle"] + 1.0) < 1e-12
