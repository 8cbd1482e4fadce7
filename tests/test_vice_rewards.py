"""The rewards a VICE run's agent learns from (harness.loop.relabel.vice_rewards), on a
hand-made minibatch with a stand-in classifier: which rows the classifier relabels, which
keep their stored reward, and which the critic values as absorbing; and how a step's replay
row marks a drop, a time-out and a NaN restart (harness.loop.transitions.transition)."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness.loop.transitions import transition
from harness.loop.relabel import vice_rewards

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


def test_drop_is_terminal_nan_restart_is_a_truncation_at_its_own_frame():
    """Four envs after one step: running, dropped, timed out (t = L), NaN-restarted (the env
    raised `done` and already shows a fresh start frame)."""
    before = {"overhead": jnp.arange(4.0)[:, None, None] * jnp.ones((4, 2, 3)),
              "proprio": jnp.arange(4.0)[:, None] * jnp.ones((4, 5))}
    after = jax.tree.map(lambda x: x + 10.0, before)
    nxt = SimpleNamespace(obs=after, reward=jnp.array([-0.1, -100.0, -0.3, 0.0]),
                          done=jnp.array([0.0, 1.0, 0.0, 1.0]),
                          metrics={"nan_reset": jnp.array([0.0, 0.0, 0.0, 1.0])},
                          info={"t": jnp.array([5, 6, 40, 0])})
    row = transition(before, jnp.zeros((4, 16)), nxt, episode_length=40)
    np.testing.assert_array_equal(np.asarray(row["terminal"]), [False, True, False, False])
    np.testing.assert_array_equal(np.asarray(row["last"]), [False, True, True, True])
    for name in before:  # the NaN row bootstraps from the frame before the restart
        got = np.asarray(row["next_obs"][name])
        np.testing.assert_array_equal(got[:3], np.asarray(after[name])[:3])
        np.testing.assert_array_equal(got[3], np.asarray(before[name])[3])
    np.testing.assert_array_equal(np.asarray(row["reward"]), np.asarray(nxt.reward))
