"""Every task: jitted reset + step, shapes equal observation_size, finite values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from tests.conftest import BATCH


# one task of each kind in CI (in-hand, pick-up, reposition); the other objects' scenes
# cost a compile each (~30 s on 2 cores) and run with REBOOT_SLOW=1
FAST_TASKS = ("valve_pose_a", "pickup_valve", "reposition_valve", "football")


@pytest.mark.parametrize("task", [
    t if t in FAST_TASKS else pytest.param(t, marks=pytest.mark.slow) for t in envs.TASKS])
def test_reset_step_shapes_and_finite(task, get_compiled):
    env, reset, step = get_compiled(task)
    state = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    action = jax.random.uniform(jax.random.PRNGKey(1), (BATCH, env.action_size),
                                minval=-1, maxval=1)
    nxt = step(state, action)
    for s in (state, nxt):
        assert {k: v.shape[1:] for k, v in s.obs.items()} == env.observation_size
        assert np.isfinite(np.asarray(s.obs["state"])).all()
        assert np.isfinite(np.asarray(s.reward)).all()
    assert set(state.metrics) == set(nxt.metrics)  # Brax wrappers need equal structure
    assert env.action_size == (16 if envs.TASK_SPECS[task].kind == "inhand" else 19)
    assert "success" in nxt.metrics and nxt.metrics["success"].shape == (BATCH,)
    assert env.mj_model.nq == nxt.pipeline_state.qpos.shape[-1]
    assert float(jnp.abs(nxt.pipeline_state.qpos - state.pipeline_state.qpos).max()) > 0


@pytest.mark.parametrize("task", ["valve_pose_a", "pickup_valve"])
def test_hold_action_keeps_the_start_targets(task, get_compiled):
    """The reference policy "hold": in-hand, the neutral cup (the fingers start within
    finger_noise of it); pick-up, the open hand with the wrist where it started."""
    env, reset, step = get_compiled(task)
    state = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    hold = jnp.broadcast_to(jnp.asarray(env.hold_action()), (BATCH, env.action_size))
    ctrl0, ctrl1 = (np.asarray(s.pipeline_state.ctrl) for s in (state, step(state, hold)))
    m = env.mj_model
    fingers = [m.actuator(f"{f}_{j}").id for f in ("index", "middle", "ring", "thumb")
               for j in ("abd", "flex0", "flex1", "flex2")]
    wrist = [m.actuator(n).id for n in ("wrist_x", "wrist_y", "wrist_z", "wrist_roll")]
    if envs.TASK_SPECS[task].kind == "inhand":
        want = [0.0, 0.35, 0.35, 0.25] * 4  # scene.NEUTRAL_FINGERS, NEUTRAL_THUMB
        assert np.abs(ctrl0[:, fingers] - want).max() <= 0.05 + 1e-6
    else:
        want = [0.0, 0.3, 0.2, 0.1] * 4  # env.PICKUP_START_FINGERS
        np.testing.assert_allclose(ctrl0[:, fingers], np.broadcast_to(want, (BATCH, 16)),
                                   atol=1e-6)
    np.testing.assert_allclose(ctrl1[:, fingers], np.broadcast_to(want, (BATCH, 16)),
                               atol=1e-5)
    np.testing.assert_allclose(ctrl1[:, wrist], ctrl0[:, wrist], atol=1e-6)


def test_delta_actions_move_targets_from_where_they_are():
    """action_mode="delta": the zero action holds the targets, a full action moves each by
    delta_scale rad, clipped to the joint's range; the observation's action slot carries the
    targets (in absolute units), so a policy sees where the next delta starts from."""
    env = envs.make("valve_pose_a", action_mode="delta", delta_scale=0.1)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    ctrl = state.pipeline_state.ctrl
    fingers = env._finger_u
    np.testing.assert_array_equal(np.asarray(env.hold_action()), np.zeros(16))
    np.testing.assert_allclose(env.command(ctrl, jnp.zeros(16)), ctrl, atol=0)
    up = np.asarray(env.command(ctrl, jnp.ones(16)))[fingers]
    want = np.minimum(np.asarray(ctrl)[fingers] + 0.1, env._finger_hi)
    np.testing.assert_allclose(up, want, atol=1e-6)
    # from the top of each range a full positive action stays at the top
    top = jnp.asarray(ctrl).at[fingers].set(env._finger_hi)
    np.testing.assert_allclose(np.asarray(env.command(top, jnp.ones(16)))[fingers],
                               env._finger_hi, atol=1e-6)
    slot = np.asarray(state.obs["state"])[21:37]  # 16 joints, 3 + 2 wrist, then the action
    np.testing.assert_allclose(slot, np.asarray(env.finger_action(ctrl[fingers])), atol=1e-6)
    absolute = envs.make("valve_pose_a")
    np.testing.assert_allclose(  # the same action means a different thing in each mode
        np.asarray(absolute.command(ctrl, jnp.ones(16)))[fingers], absolute._finger_hi,
        atol=1e-6)


def test_delta_observation_carries_the_wrist_targets_where_the_wrist_moves():
    """Reposition in delta mode: the action slot's wrist entries are the wrist targets
    (normalized over their ranges), not the last deltas; a wrist pressed against the table
    lags its target, and the force it presses with follows that gap."""
    env = envs.make("reposition_valve", action_mode="delta")
    data = env._data0
    wrist = env._wrist_u[:3]
    ctrl = np.asarray(data.ctrl).copy()
    ctrl[wrist] = [0.05, -0.1, 0.02]  # the lowest z target: below the palm's reach
    data = data.replace(ctrl=jnp.asarray(ctrl))
    state = np.asarray(env._obs(data, jnp.full(19, 0.5))["state"])
    slot = state[21:40]
    lo, hi = env._wrist_lo[:3], env._wrist_hi[:3]
    np.testing.assert_allclose(slot[:3], 2 * (ctrl[wrist] - lo) / (hi - lo) - 1, atol=1e-6)
    np.testing.assert_allclose(slot[:3], [0.25, -0.5, -1.0], atol=1e-6)
    np.testing.assert_allclose(slot[3:], np.asarray(env.finger_action(ctrl[env._finger_u])),
                               atol=1e-6)
    layout = dict(env.robot_spec()["state_layout"])
    assert layout["previous_action_slot_wrist_and_finger_targets_normalized"] == 19


@pytest.mark.parametrize("field,value,allowed", [("action_mode", "relative", "absolute, delta"),
                                                 ("delta_scale", 0.0, "0..0.5 rad")])
def test_action_mode_fields_are_validated(field, value, allowed):
    with pytest.raises(ValueError, match=f"{field}=.*allowed: {allowed}"):
        envs.make("valve_pose_a", **{field: value})
