"""Every task: jitted reset + step, shapes equal observation_size, finite values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from tests.conftest import BATCH


@pytest.mark.parametrize("task", envs.TASKS)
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
