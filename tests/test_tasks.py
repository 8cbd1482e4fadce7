"""Registry, config validation and the success angle, against hand-derived values."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import envs


def quat(axis, deg):
    a = math.radians(deg) / 2
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([math.cos(a), *(math.sin(a) * axis)])


def test_registry_lists_exactly_the_paper_tasks():
    assert envs.TASKS == ("valve_pose_a", "valve_pose_b", "tpipe", "football",
                          "pickup_valve", "pickup_tpipe", "pickup_football",
                          "reposition_valve")


def test_generated_valve_goals_spread_and_avoid_both_poses():
    """Every prefix of the generated goals (what prior_scaling's 1, 2, 4, 8 take) spreads
    over the valve's 120-deg period, and none is within 10 deg of pose A (0) or pose B
    (180 = 60 mod 120), measured on the circle of period 120 (hand-derived gaps)."""
    yaws = envs.tasks.valve_goal_yaws()
    assert len(yaws) == len(envs.VALVE_GOAL_TASKS) == 8
    gap = lambda a, b: abs((a - b + 60.0) % 120.0 - 60.0)
    assert min(gap(y, c) for y in yaws for c in (0.0, 60.0)) >= 10.0
    assert gap(10.0, 115.0) == 15.0 and gap(74.2, 28.3) == pytest.approx(45.9)
    for n, least in ((2, 40.0), (4, 15.0), (8, 5.0)):  # spread of each prefix
        p = yaws[:n]
        assert min(gap(a, b) for i, a in enumerate(p) for b in p[i + 1:]) >= least, (n, p)
    # the paper's eight keep their names, order and ids; the generated goals come after
    assert envs.ALL_TASKS[:8] == envs.TASKS
    assert envs.ALL_TASKS[8:] == envs.VALVE_GOAL_TASKS


@pytest.mark.parametrize("task", [t for t in envs.ALL_TASKS
                                  if envs.TASK_SPECS[t].kind == "inhand"])
def test_goal_yaw_puts_the_body_axis_on_the_target(task):
    yaw = math.degrees(envs.tasks.goal_yaw(task))
    assert float(envs.angle_error_deg(task, quat([0, 0, 1], yaw))) < 1e-3
    assert float(envs.angle_error_deg(task, quat([0, 0, 1], yaw + 7.0))) == pytest.approx(
        7.0, abs=1e-3)


def test_unknown_task_names_the_valid_ones():
    with pytest.raises(ValueError, match="valve_pose_a.*reposition_valve"):
        envs.make("valve_pose_c")


def test_unknown_override_names_the_valid_ones():
    with pytest.raises(ValueError, match="allowed: .*privileged"):
        envs.make("tpipe", privilegd=True)


def test_bad_override_value_names_the_field():
    with pytest.raises(ValueError, match="timestep"):
        envs.make("tpipe", timestep=0.03)
    with pytest.raises(ValueError, match="reward_scales key 'bogus'.*orientation"):
        envs.make("tpipe", reward_scales={"bogus": 1.0})
    # the list form (YAML, `--set reward_scales=[[drop,-20]]`) is the same config
    assert envs.make_config(reward_scales=[["drop", -20]]) == \
        envs.make_config(reward_scales={"drop": -20.0})
    with pytest.raises(ValueError, match=r"reward_scales=\['drop'\]; allowed"):
        envs.make_config(reward_scales=["drop"])


@pytest.mark.parametrize("task,q,expected", [
    ("valve_pose_a", quat([0, 0, 1], 0), 0.0),
    ("valve_pose_b", quat([0, 0, 1], 0), 60.0),  # nearest leg to -x is the one at 120 deg
    ("valve_pose_a", quat([0, 0, 1], 30), 30.0),
    ("valve_pose_b", quat([0, 0, 1], 30), 30.0),  # legs at 30/150/270: 150 is 30 from 180
    ("valve_pose_a", quat([0, 1, 0], 10), 10.0),  # tilt out of the plane counts (3-D angle)
    ("valve_pose_a", quat([0, 0, 1], 64), 56.0),  # legs at 64/184/304: 304 is 56 from 360
    ("tpipe", quat([0, 0, 1], 0), 180.0),
    ("tpipe", quat([0, 0, 1], 176), 4.0),
    ("football", quat([0, 0, 1], 177), 3.0),  # either end may point to the wall
    ("football", quat([0, 0, 1], 90), 90.0),
    ("football", quat([1, 0, 0], 70), 0.0),  # spin about the long axis is free
])
def test_angle_error_hand_derived(task, q, expected):
    assert float(envs.angle_error_deg(task, q)) == pytest.approx(expected, abs=1e-3)


def test_angle_error_batched_and_small_angles_precise():
    qs = np.stack([quat([0, 0, 1], d) for d in (0.01, 0.5, 4.99, 5.01)])
    got = np.asarray(envs.angle_error_deg("valve_pose_a", qs))
    np.testing.assert_allclose(got, [0.01, 0.5, 4.99, 5.01], atol=2e-3)


def test_angle_error_refuses_tasks_without_goal_pose():
    with pytest.raises(ValueError, match="pickup_valve.*allowed: valve_pose_a"):
        envs.angle_error_deg("pickup_valve", quat([0, 0, 1], 0))


def _reposition_step(obj_xy, palm, prev_reach, vel=(0.0, 0.0, 0.0)):
    from envs import rewards
    task = envs.TASK_SPECS["reposition_valve"]
    meas = {"obj_com": jnp.array([*obj_xy, 0.02]), "palm_center": jnp.asarray(palm),
            "obj_pos": jnp.zeros(3), "obj_quat": jnp.array([1.0, 0, 0, 0]),
            "obj_vel": jnp.asarray(vel)}
    return rewards.evaluate(task, rewards.scales(task, ()), meas, {"prev_reach": prev_reach})


def test_reposition_reward_hand_derived():
    """On the table: -10 x centre distance + 10 x the palm's approach; off the table (past
    +-0.2 m): the episode ends with -1000 x the distance, 100 steps of staying there."""
    reward, done, metrics, info = _reposition_step((0.03, 0.04), (0.03, 0.04, 0.12), 0.15)
    assert float(done) == 0.0
    np.testing.assert_allclose(float(reward), -10 * 0.05 + 10 * (0.15 - 0.10), atol=1e-5)
    np.testing.assert_allclose(float(info["prev_reach"]), 0.10, atol=1e-6)
    np.testing.assert_allclose(float(metrics["centre_distance"]), 0.05, atol=1e-6)
    reward, done, metrics, _ = _reposition_step((0.21, 0.0), (0.21, 0.0, 0.12), 0.10,
                                                vel=(0.6, 0.0, 0.8))
    assert float(done) == 1.0
    np.testing.assert_allclose(float(metrics["object_speed"]), 1.0, atol=1e-6)  # m/s
    np.testing.assert_allclose(float(reward), -10 * 0.21 - 1000 * 0.21, atol=1e-3)
    # staying put at that spot for a whole episode costs no more than leaving the table
    assert float(reward) <= -10 * 0.21 * 100
