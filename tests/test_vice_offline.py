"""`reboot vice-offline`: the replay reader, the held-out split, the scores against
hand-derived values, a classifier trained on a toy set, and the command end to end."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from algos.vice import VICEConfig
from harness.checks import vice_offline as vo

S = 32
SMALL = VICEConfig(batch_size=16, encoder_kwargs=(("features", (8, 8)), ("strides", (2, 2)),
                                                  ("latent", 16)))


def _yaw_quat(deg):
    h = math.radians(deg) / 2
    return [math.cos(h), 0.0, 0.0, math.sin(h)]


def test_buffer_states_reads_valid_slots_in_order_with_their_angles(tmp_path):
    # a ring of 6 slots, ptr 2 after an ordinary add: oldest slot 3, then 4, 5, 0, 1, and
    # slot 2 (the tentative next frame) last. Slot 5 is frame-only (an episode's end).
    yaw = [60.0, 90.0, 0.0, 10.0, 30.0, 45.0]
    in_palm = [1, 1, 0, 1, 1, 1]
    obj = np.array([_yaw_quat(y) + [p] + [0.0] * 5 for y, p in zip(yaw, in_palm)], np.float32)
    img = np.arange(6, dtype=np.uint8)[:, None, None, None] * np.ones((1, S, S, 3), np.uint8)
    np.savez(tmp_path / "buffer-seed0.npz", **{"obs/overhead": img, "obs/palm": img + 10},
             object=obj, valid=np.array([1, 1, 0, 1, 1, 0], bool), ptr=np.array(2))
    d = vo.buffer_states([tmp_path / "buffer-seed0.npz"], "valve_pose_a", block=2)
    assert d["overhead"][:, 0, 0, 0].tolist() == [3, 4, 0, 1]  # chronological valid slots
    assert d["palm"][:, 0, 0, 0].tolist() == [13, 14, 10, 11]
    # the valve's legs repeat every 120 deg: yaw 10 -> 10, 30 -> 30, 60 -> 60, 90 -> 30
    assert np.allclose(d["angle_error"], [10.0, 30.0, 60.0, 30.0], atol=1e-3)
    assert d["in_palm"].tolist() == [True, True, True, True]
    assert d["success"].tolist() == [False] * 4
    assert d["group"].tolist() == [0, 0, 1, 1]


def test_split_holds_out_whole_blocks():
    groups = np.repeat(np.arange(8), 5)
    held = vo.split_groups(groups, 0.25, seed=3)
    assert held.sum() == 10  # 2 of 8 blocks of 5
    for g in range(8):  # a block is all in or all out
        assert len(set(held[groups == g])) == 1
    assert not vo.split_groups(groups, 0.01, seed=3).all()  # at least one block held ...
    assert vo.split_groups(groups, 0.01, seed=3).any()
    assert not vo.split_groups(groups, 0.99, seed=3).all()  # ... and one left to train on
    with pytest.raises(ValueError, match="need >= 2"):
        vo.split_groups(np.zeros(4, int), 0.5, seed=0)


def _mean_brightness(_, obs):
    return jnp.mean(obs["overhead"].astype(jnp.float32), axis=(1, 2, 3))


def test_score_against_hand_derived_values():
    # a "classifier" whose logit is the overhead image's brightness
    def imgs(levels):
        return np.array(levels, np.uint8)[:, None, None, None] * np.ones((1, S, S, 3), np.uint8)
    goals = {"overhead": imgs([200, 50])}
    states = {"overhead": imgs([100, 150, 10, 250]), "success": np.array([0, 1, 0, 0], bool),
              "angle_error": np.array([40.0, 3.0, 90.0, 20.0]),
              "in_palm": np.array([1, 1, 1, 0], bool)}
    r = vo.score(_mean_brightness, None, goals, states, ("overhead",))
    # pooled positives {200, 50, 150} vs negatives {100, 10, 250}: of 9 pairs 200 beats
    # 100, 10; 50 beats 10; 150 beats 100, 10 -> 5/9
    assert r["auc_pooled"] == pytest.approx(5 / 9)
    # goals {200, 50} vs all four states: 200 beats 100, 150, 10; 50 beats 10 -> 4/8
    assert r["auc_goals_vs_states"] == pytest.approx(0.5)
    assert r["auc_states"] == pytest.approx(2 / 3)  # 150 beats 100 and 10, not 250
    # in-palm states: brightness 100, 150, 10 vs -angle -40, -3, -90: same order -> 1
    assert r["spearman_reward_angle"] == pytest.approx(1.0)
    assert vo.meets(r) == {"auc_pooled": False, "spearman_reward_angle": True}


def _toy(n, rng, goal):
    """Two cameras of noisy grey images: goals bright; a non-goal darker the further its
    angle error (10..120 deg) is from the goal's 0."""
    err = np.zeros(n) if goal else rng.uniform(10.0, 120.0, n)
    level = 200.0 - 1.5 * err
    x = {c: np.clip(level[:, None, None, None] + rng.normal(0, 20, (n, S, S, 3)), 0, 255
                    ).astype(np.uint8) for c in ("overhead", "palm")}
    x.update(angle_error=err, in_palm=np.ones(n, bool), success=err <= 5.0)
    return x


@pytest.fixture(scope="module")
def toy_result():
    rng = np.random.default_rng(0)
    return vo.train_and_score(SMALL, _toy(64, rng, True), _toy(256, rng, False),
                              _toy(32, rng, True), _toy(128, rng, False), steps=60,
                              log=lambda *_: None)


def test_the_classifier_learns_the_toy_set(toy_result):
    sc = toy_result["scores"]
    assert sc["auc_pooled"] >= 0.9 and sc["auc_goals_vs_states"] >= 0.9
    assert sc["spearman_reward_angle"] >= 0.5
    assert sc["reward_success"] is None  # no successful state among the held-out ones
    curve = toy_result["curve"]
    assert [r["step"] for r in curve] == [60]  # one scan of all 60 steps
    assert toy_result["cameras"] == ["overhead", "palm"]


def test_vice_offline_command_end_to_end(tmp_path):
    from harness import cli
    out = tmp_path / "r.json"
    assert cli.main(["vice-offline", "--preset", "smoke", "--size", "32", "--steps", "3",
                     "--goals", "4", "--heldout-goals", "4", "--states", "4",
                     "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["negatives"]["kind"] == "random_actions"
    assert (r["train_states"], r["heldout_states"], r["steps"]) == (4, 4, 3)
    assert r["image_size"] == 32 and r["batch_size"] == 8
    assert set(r["meets_targets"]) == set(vo.TARGETS)
    assert r["auc_goals_vs_states"] is None or 0.0 <= r["auc_goals_vs_states"] <= 1.0
    assert cli.main(["vice-offline", "--steps", "0", "--out", str(out)]) == 2
