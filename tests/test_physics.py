"""Physical sanity on small CPU batches: objects rest in the palm, no NaN escapes a step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import scene
from tests.conftest import BATCH


@pytest.mark.parametrize("task", ["valve_pose_a", "tpipe", "football"])
def test_object_stays_in_open_palm_for_10_seconds(task, get_compiled):
    env, reset, step = get_compiled(task)
    state = reset(jax.random.split(jax.random.PRNGKey(3), BATCH))
    neutral = list(scene.NEUTRAL_FINGERS) * 3 + list(scene.NEUTRAL_THUMB)
    action = jnp.tile(env.finger_action(jnp.asarray(neutral)), (BATCH, 1))
    for _ in range(100):  # 100 control steps of 0.1 s
        state = step(state, action)
        assert np.asarray(state.metrics["in_palm"]).all()
        assert not np.asarray(state.done).any()
    assert np.asarray(state.metrics["nan_reset"]).sum() == 0


def test_nan_env_is_reset_and_counted_not_propagated(get_compiled):
    env, reset, step = get_compiled("valve_pose_a")
    state = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    d = state.pipeline_state
    state = state.replace(pipeline_state=d.replace(qvel=d.qvel.at[0].set(jnp.nan)))
    nxt = step(state, jnp.zeros((BATCH, env.action_size)))
    assert np.asarray(nxt.metrics["nan_reset"]).tolist() == [1.0] + [0.0] * (BATCH - 1)
    assert float(nxt.done[0]) == 1.0
    for leaf in jax.tree.leaves((nxt.obs, nxt.reward, nxt.metrics, nxt.pipeline_state.qpos,
                                 nxt.pipeline_state.qvel)):
        assert np.isfinite(np.asarray(leaf)).all()
    # the reset env starts over (in the palm, at rest) and keeps stepping normally
    again = step(nxt, jnp.zeros((BATCH, env.action_size)))
    assert np.asarray(again.metrics["nan_reset"]).sum() == 0
    assert float(again.metrics["in_palm"][0]) == 1.0


@pytest.mark.parametrize("task", ["valve_pose_a", "pickup_football"])
def test_random_actions_stay_finite(task, get_compiled):
    env, reset, step = get_compiled(task)
    state = reset(jax.random.split(jax.random.PRNGKey(5), BATCH))
    key = jax.random.PRNGKey(6)
    nans = 0
    for _ in range(150):
        key, k = jax.random.split(key)
        state = step(state, jax.random.uniform(k, (BATCH, env.action_size), minval=-1,
                                               maxval=1))
        nans += int(np.asarray(state.metrics["nan_reset"]).sum())
    assert nans == 0
    assert np.isfinite(np.asarray(state.pipeline_state.qpos)).all()


def test_dropped_object_terminates_inhand_episode(get_compiled):
    env, reset, step = get_compiled("football")
    state = reset(jax.random.split(jax.random.PRNGKey(1), BATCH))
    d = state.pipeline_state
    q = env.mj_model.jnt_qposadr[env.mj_model.joint("object").id]
    qpos = d.qpos.at[:, q:q + 3].set(jnp.array([0.0, 0.3, 0.05]))  # off the palm, on table
    nxt = step(state.replace(pipeline_state=d.replace(qpos=qpos)),
               jnp.zeros((BATCH, env.action_size)))
    assert np.asarray(nxt.done).all()
    assert np.asarray(nxt.metrics["reward/drop"] < 0).all()
    assert not np.asarray(nxt.metrics["success"]).any()
