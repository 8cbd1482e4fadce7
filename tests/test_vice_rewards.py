"""The rewards a VICE run's agent learns from (harness.loop.vice_rewards), on a hand-made
minibatch with a stand-in classifier: which rows the classifier relabels, which keep their
stored reward, and which the critic values as absorbing."""

from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

from harness.loop import vice_rewards

# a classifier whose log p is read off the frame: pixel value v -> reward -v / 100
VICE = SimpleNamespace(reward=lambda state, obs: -obs["overhead"][:, 0, 0, 0] / 100.0)


def _batch():
    """Two updates x three rows: an online row, a same-object prior row (task 0), another
    object's prior row (task 2); the last of each update ends in a drop."""
    frames = jnp.array([[100, 200, 50], [150, 120, 80]], jnp.float32)
    return {"next_obs": {"overhead": jnp.broadcast_to(frames[..., None, None, None],
                                                      (2, 3, 2, 2, 3))},
            "reward": jnp.array([[-9.0, -9.0, -0.7], [-9.0, -9.0, -0.4]]),
            "is_prior": jnp.array([[False, True, True]] * 2),
            "task_id": jnp.array([[0, 0, 2]] * 2),
            "terminal": jnp.array([[False, False, True]] * 2)}


@pytest.mark.parametrize("absorbing", [True, False])
def test_live_static_and_absorbing_rows(absorbing):
    batch, mean = vice_rewards(VICE, None, _batch(), jnp.array([0, 1]), absorbing)
    per_step = np.array([[-1.0, -2.0, -0.7], [-1.5, -1.2, -0.4]])  # live, live, static
    np.testing.assert_allclose(np.asarray(batch["reward"]), per_step, rtol=1e-6)
    assert float(mean) == pytest.approx(per_step.mean())
    if absorbing:  # the drop rows, for the critic (algos/rlpd.py)
        np.testing.assert_array_equal(np.asarray(batch["absorbing"]), [[0, 0, 1]] * 2)
    else:
        assert "absorbing" not in batch


def test_ground_truth_batches_pass_through():
    b = _batch()
    out, mean = vice_rewards(None, None, b, jnp.array([0]), absorbing=False)
    assert out is b and float(mean) == pytest.approx(float(jnp.mean(b["reward"])))
