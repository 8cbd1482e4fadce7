"""The MPPI planner (harness/checks/mppi.py): its scorer gives the env's ground-truth reward on
states built by hand, its returns stop at a drop, its weights are MPPI's, and `reboot mppi`
plays whole episodes in C MuJoCo and refuses bad settings."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

import envs
from harness import cli
from harness.checks import mppi
from harness.checks.mppi import MPPIConfig, plan_weights, sequence_returns


@pytest.fixture(scope="module")
def world():
    env = envs.make("valve_pose_a", episode_length=6)
    start = jax.jit(env.reset)(jax.random.PRNGKey(0))
    return env, start, mppi.make_scorer(env)


def _object_qpos(env):
    return env.mj_model.jnt_qposadr[env.mj_model.joint("object").id]


def test_scorer_on_hand_made_states(world):
    """Three states of one sequence: the start (no progress), the valve turned to the goal
    and at rest (success, progress = the degrees gained), the valve 30 cm off the palm
    (dropped: the -100 charge)."""
    env, start, score = world
    ps = start.pipeline_state
    q0, v0 = np.asarray(ps.qpos), np.zeros(env.mj_model.nv)
    o = _object_qpos(env)
    angle0 = float(envs.angle_error_deg("valve_pose_a", q0[o + 3:o + 7]))
    at_goal = q0.copy()
    at_goal[o + 3:o + 7] = [1.0, 0.0, 0.0, 0.0]  # a leg along +x: 0 deg
    off = at_goal.copy()
    off[o:o + 3] += [0.3, 0.0, 0.0]
    qpos = np.stack([q0, at_goal, off])[None]
    qvel = np.stack([v0, v0, v0])[None]
    reward, done, success, after = score(qpos, qvel, {"prev_angle": np.float32(angle0)})
    reward, done, success = (np.asarray(x)[0] for x in (reward, done, success))
    assert done.tolist() == [0.0, 0.0, 1.0]
    assert success.tolist() == [0.0, 1.0, 0.0]
    np.testing.assert_allclose(reward[0], -angle0 / 180.0, atol=2e-3)
    np.testing.assert_allclose(reward[1], 0.1 * angle0 + 1.0, atol=2e-3)
    np.testing.assert_allclose(reward[2], -100.0, atol=2e-3)  # 0 deg, no progress, dropped
    assert float(after["prev_angle"][0]) == pytest.approx(0.0, abs=1e-3)


def test_returns_stop_at_the_first_drop():
    reward = np.array([[1.0, 2.0, 4.0], [1.0, -100.0, 5.0], [-1.0, 1.0, -100.0]])
    done = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    np.testing.assert_allclose(sequence_returns(reward, done), [7.0, -99.0, -100.0])


def test_weights_are_a_softmax_over_the_spread():
    w = plan_weights(np.array([0.0, 1.0, 2.0]), temperature=0.5)
    z = np.exp(np.array([-2.0, -1.0, 0.0]))  # (r - max) / (temperature x spread of 2)
    np.testing.assert_allclose(w, z / z.sum())
    assert plan_weights(np.full(4, 3.0), 0.1).tolist() == [0.25] * 4  # equal returns


def test_diverged_rollouts_weigh_nothing():
    """C MuJoCo restarts an unstable rollout at time 0 (qpos0): its clock stops rising, it is
    flagged, and its return of -inf gets no weight; all -inf weigh alike."""
    times = np.array([[1.01, 1.02, 1.03], [1.01, 0.0, 0.01], [1.0, 1.01, 1.02]])
    assert mppi.diverged(1.0, times).tolist() == [False, True, True]
    w = plan_weights(np.array([0.0, -np.inf, 2.0]), temperature=0.5)
    z = np.exp(np.array([-2.0, 0.0]))
    np.testing.assert_allclose(w, [z[0] / z.sum(), 0.0, z[1] / z.sum()])
    assert plan_weights(np.full(2, -np.inf), 0.1).tolist() == [0.5, 0.5]


def test_checked_plan_falls_back_to_the_best_sample():
    """The average is applied where its own rollout scores at least the best sample's return;
    otherwise the best sampled sequence is the plan."""
    actions = np.arange(3 * 2 * 1, dtype=float).reshape(3, 2, 1)
    returns = np.array([-5.0, -1.0, -3.0])
    average = np.full((2, 1), 9.0)
    plan, fell = mppi.choose_plan(average, -1.0, actions, returns)  # ties keep the average
    assert not fell and plan is average
    plan, fell = mppi.choose_plan(average, -1.5, actions, returns)
    assert fell and plan.tolist() == actions[1].tolist()


def test_reposition_scorer_charges_the_table_edge():
    """reposition_valve through the planner's scorer (the env's own `score`) on states built
    by hand, the palm still at the reset's wrist (0, 0, 0.2), palm down, so its centre is
    PALM_FACE lower: (0, 0, 0.189). The valve 5 cm from the centre: -10 x 0.05 plus 10 x the
    palm's approach from the previous 0.25 m; then 25 cm out, past the 0.2 m edge: the episode
    ends with -1000 x 0.25 on top, and a sequence's return counts nothing after it."""
    from envs import scene
    env = envs.make("reposition_valve", episode_length=4)
    m = env.mj_model
    start = jax.jit(env.reset)(jax.random.PRNGKey(0))
    q0 = np.asarray(start.pipeline_state.qpos).copy()
    q0[[m.jnt_qposadr[m.joint(n).id] for n in ("wrist_x", "wrist_y", "wrist_z")]] = 0, 0, 0.2
    o = _object_qpos(env)
    q0[o + 3:o + 7] = [1.0, 0.0, 0.0, 0.0]
    rest = scene.OBJECT_SPECS["valve"].rest_height  # the hub (the centre of mass) height
    states = []
    for xy in ((0.03, 0.04), (0.25, 0.0), (0.0, 0.0)):
        q = q0.copy()
        q[o:o + 3] = [*xy, rest]
        states.append(q)
    qpos, qvel = np.stack(states)[None], np.zeros((1, 3, m.nv))
    reward, done, _, _ = mppi.make_scorer(env)(qpos, qvel, {"prev_reach": np.float32(0.25)})
    reward, done = np.asarray(reward)[0], np.asarray(done)[0]
    palm = np.array([0.0, 0.0, 0.2 - scene.PALM_FACE])
    reach = [np.linalg.norm(np.array([*xy, rest]) - palm) for xy in ((0.03, 0.04), (0.25, 0))]
    expected = [-10 * 0.05 + 10 * (0.25 - reach[0]),
                -10 * 0.25 - 1000 * 0.25 + 10 * (reach[0] - reach[1])]
    assert done.tolist()[:2] == [0.0, 1.0]
    np.testing.assert_allclose(reward[:2], expected, atol=2e-3)
    # leaving the table costs more than staying put 25 cm out for a whole 100-step episode
    assert reward[1] <= -10 * 0.25 * 100
    np.testing.assert_allclose(sequence_returns(reward[None], done[None]), [sum(expected)],
                               atol=3e-3)


def test_planner_plays_episodes_and_the_cli_writes_them(world, tmp_path, capsys):
    """Two 6-step episodes with 8 samples of 2 steps: whole episodes, in the reference
    file's layout (so `reboot plot --reference` draws it)."""
    out = tmp_path / "mppi.json"
    rc = cli.main(["mppi", "--task", "valve_pose_a", "--episodes", "2", "--samples", "8",
                   "--horizon", "2", "--out", str(out), "--set", "episode_length=6"])
    assert rc == 0, capsys.readouterr().err
    rec = json.loads(out.read_text())
    assert rec["episodes"] == 2 and rec["episode_length"] == 6
    assert rec["planner"] == {"method": "mppi", "samples": 8, "horizon": 2, "noise": 0.3,
                              "temperature": 0.1, "checked": True}
    assert rec["simulator"].startswith("C MuJoCo")
    eps = rec["per_episode"]
    assert len(eps) == 2 and all(e["steps"] == 6 or e["dropped"] for e in eps)
    level = rec["policies"]["mppi"]
    assert level["success"] == pytest.approx(np.mean([e["success"] for e in eps]))
    assert level["return"] == pytest.approx(np.mean([e["return"] for e in eps]))
    assert all(np.isfinite(e["return"]) for e in eps)
    assert all(0 <= e["success_steps"] <= e["steps"] and e["success_steps"] >= e["success"]
               for e in eps)
    assert all(0 <= e["fallback_steps"] <= e["steps"] and not e["diverged"] for e in eps)
    assert "mjx_gap" not in rec
    # an existing file stays: the next measurement goes next to it
    assert cli.main(["mppi", "--task", "valve_pose_a", "--episodes", "2", "--samples", "8",
                     "--horizon", "2", "--out", str(out), "--set", "episode_length=6"]) == 0
    assert json.loads(out.read_text()) == rec and (tmp_path / "mppi-2.json").exists()


def test_mjx_lands_where_c_mujoco_does(world):
    """The same model in both simulators: one control step from the planner's states lands
    the object, on average, within half a degree and half a millimetre of C MuJoCo's (0.21
    deg and 0.23 mm on these, while the settling valve moved 1.2 deg and 1.5 mm a step)."""
    rec = mppi.mppi_levels("valve_pose_a", 2, 0, MPPIConfig(samples=8, horizon=2),
                           log=lambda *_: None, check_mjx=5, episode_length=6)
    gap = rec["mjx_gap"]
    assert gap["steps"] == 5
    assert gap["angle_gap_deg"]["mean"] < 0.5 and gap["position_gap_mm"]["mean"] < 0.5, gap
    assert gap["angle_change_deg"]["mean"] > 0.0


@pytest.mark.parametrize("field,value", [("samples", 1), ("horizon", 0), ("noise", 0.0),
                                         ("temperature", -1.0), ("checked", 1)])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"{field}="):
        MPPIConfig(**{field: value})


def test_cli_refuses_bad_settings_in_one_line(tmp_path, capsys):
    out = tmp_path / "x.json"
    assert cli.main(["mppi", "--task", "valve_pose_a", "--samples", "1",
                     "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "samples=1" in err and not out.exists()
