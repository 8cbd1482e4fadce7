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
