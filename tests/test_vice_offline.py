"""`reboot vice-offline`: the replay reader, the held-out split, the scores against
hand-derived values, a classifier trained on a toy set, and the command end to end."""

import dataclasses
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
    """Two cameras of noisy grey images with a bright bar whose contrast fades with the
    angle error: full at a goal (0 deg), gone at 120 deg (non-goals: 10..120 deg). The
    encoder's LayerNorm removes an image's overall brightness, not a bar's contrast."""
    err = np.zeros(n) if goal else rng.uniform(10.0, 120.0, n)
    imgs = rng.normal(60, 15, (n, S, S, 3))
    imgs[:, 12:20, 6:26] += 160 * (1.0 - err / 120.0)[:, None, None, None]
    x = {c: np.clip(imgs, 0, 255).astype(np.uint8) for c in ("overhead", "palm")}
    x.update(angle_error=err, in_palm=np.ones(n, bool), success=err <= 5.0)
    return x


@pytest.fixture(scope="module")
def toy_result():
    # the "gemm" lowering of the same convolutions: XLA's CPU convolution is ~15x slower
    # under the gradient penalty's double backward (0.5 vs 7 s a step at B = 64, 32x32)
    cfg = dataclasses.replace(SMALL, encoder_kwargs=SMALL.encoder_kwargs + (("conv", "gemm"),))
    rng = np.random.default_rng(0)
    return vo.train_and_score(cfg, _toy(64, rng, True), _toy(256, rng, False),
                              _toy(32, rng, True), _toy(128, rng, False), steps=100,
                              log=lambda *_: None)


def test_the_classifier_learns_the_toy_set(toy_result):
    # untrained (1 step) it scores AUC 0.54 and Spearman 0.09 on this set (2026-12-22)
    sc = toy_result["scores"]
    assert sc["auc_pooled"] >= 0.9 and sc["auc_goals_vs_states"] >= 0.9
    assert sc["spearman_reward_angle"] >= 0.5
    assert sc["reward_success"] is None  # no successful state among the held-out ones
    assert [r["step"] for r in toy_result["curve"]] == [100]  # one scan of all 100 steps
    assert toy_result["cameras"] == ["overhead", "palm"]


def _fake_run(out, rng):
    """A ground-truth pixel RUN_DIR (config.yaml + one saved ring of 120 slots, the last a
    frame-only slot) whose frames are `_toy` images of the valve's yaw error."""
    import yaml

    from harness import config, rundir
    cfg = config.build("smoke", "valve_pose_a", {"run.reward": "ground_truth"})
    out.mkdir()
    (out / "config.yaml").write_text(yaml.safe_dump(rundir.meta(cfg, [], None, None)))
    yaw = rng.uniform(10.0, 60.0, 120)  # below 60: the valve's angle error is the yaw
    imgs = rng.normal(60, 15, (120, S, S, 3))
    imgs[:, 12:20, 6:26] += 160 * (1.0 - yaw / 60.0)[:, None, None, None]
    imgs = np.clip(imgs, 0, 255).astype(np.uint8)
    obj = np.array([_yaw_quat(y) + [1.0] + [0.0] * 5 for y in yaw], np.float32)
    valid = np.ones(120, bool)
    valid[-1] = False
    np.savez(out / "buffer-seed0.npz", **{"obs/overhead": imgs, "obs/palm": imgs},
             object=obj, valid=valid, ptr=np.array(119))
    return yaw


def test_vice_offline_command_end_to_end(tmp_path, monkeypatch):
    """CLI -> config -> the run's replay -> held-out blocks -> training -> scores -> JSON.
    The goal images are `_toy` goals (appendix E's collection is tested in test_goals.py
    and compiles the pixel env for ~30 s here)."""
    from envs import goals as goals_lib
    from harness import cli
    rng = np.random.default_rng(0)
    yaw = _fake_run(tmp_path / "gt", rng)
    scales = []  # the goals' finger motion: run.goal_finger_scale, both sets

    def collect(task, n, size, seed, render_method, finger_scale):
        scales.append(finger_scale)
        return _toy(n, np.random.default_rng(seed), True)

    monkeypatch.setattr(goals_lib, "collect", collect)
    out = tmp_path / "r.json"
    args = ["vice-offline", "--run", str(tmp_path / "gt"), "--preset", "smoke", "--steps",
            "4", "--goals", "16", "--heldout-goals", "8", "--block", "10", "--out", str(out)]
    assert cli.main(args) == 0
    assert scales == [0.15, 0.15]
    r = json.loads(out.read_text())
    assert r["negatives"]["kind"] == "replay" and r["negatives"]["reward"] == "ground_truth"
    assert r["negatives"]["files"] == ["buffer-seed0.npz"]
    # 119 valid slots in 12 blocks of 10 (the last of 9): 3 blocks held out
    assert r["train_states"] + r["heldout_states"] == 119
    assert r["heldout_states"] in (29, 30)
    assert (r["image_size"], r["batch_size"], r["steps"], r["goals"]) == (32, 8, 4, 16)
    assert r["heldout_state_success_rate"] == 0.0 and yaw.min() > 5.0
    assert set(r["meets_targets"]) == set(vo.TARGETS)
    for k in ("auc_pooled", "auc_goals_vs_states", "spearman_reward_angle"):
        assert 0.0 <= abs(r[k]) <= 1.0
    assert cli.main(["vice-offline", "--steps", "0", "--out", str(out)]) == 2
    assert cli.main(["vice-offline", "--run", str(tmp_path), "--out", str(out)]) == 2
