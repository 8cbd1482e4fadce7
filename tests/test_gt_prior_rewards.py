"""Ground-truth runs reward same-object prior rows for their own task, from stored object
states, as VICE runs do with their classifier (issue: pose B must not learn pose A's
rewards on half of every batch)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import rewards
from harness import prior
from harness.loop import iteration as loop, relabel
from tests.conftest import BATCH


def _rollout(get_compiled, steps=6):
    """valve_pose_a, random actions: (object states before/after, done, env reward, the
    physics states after) of each step, leaves [steps, BATCH, ...]."""
    env, reset, step = get_compiled("valve_pose_a")
    state = reset(jax.random.split(jax.random.PRNGKey(3), BATCH))
    objs = jax.jit(jax.vmap(env.object_state))
    rows = []
    for t in range(steps):
        a = jax.random.uniform(jax.random.PRNGKey(10 + t), (BATCH, 16), minval=-1, maxval=1)
        nxt = step(state, a)
        rows.append((objs(state.pipeline_state), objs(nxt.pipeline_state), nxt.done,
                     nxt.reward, nxt.pipeline_state, state.pipeline_state))
        state = nxt
    return env, rows


def test_stored_object_states_give_each_pose_its_own_env_reward(get_compiled):
    env_a, rows = _rollout(get_compiled)
    env_b = envs.make("valve_pose_b")
    score_b = jax.jit(jax.vmap(lambda d, prev: env_b.score(d, {"prev_angle": prev})))
    angle_b = jax.vmap(lambda d: rewards.angle_error_deg(
        "valve_pose_b", env_b._measure(d)["obj_quat"]))
    scale = lambda e: rewards.scales(e.task, ())
    moved = 0.0
    for before, after, done, reward, data, data_before in rows:
        # the source task's own reward, from what replay stores
        mine = rewards.inhand_reward(env_a.task, scale(env_a), before[:, :4], after[:, :4],
                                     after[:, 4], done)
        np.testing.assert_allclose(mine, reward, rtol=1e-5, atol=1e-4)
        # pose B's reward of the same steps, as pose B's env scores those physics states
        want = score_b(data, angle_b(data_before))[0]
        got = rewards.inhand_reward(env_b.task, scale(env_b), before[:, :4], after[:, :4],
                                    after[:, 4], done)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
        moved += float(jnp.abs(got - reward).max())
    assert moved > 0.1  # the poses differ: the relabel changes rewards


def test_relabel_touches_only_same_object_in_hand_prior_rows():
    task = envs.TASK_SPECS["valve_pose_b"]
    fn = lambda *a: rewards.inhand_reward(task, rewards.scales(task, ()), *a)
    ids = jnp.asarray(relabel.ground_truth_ids("valve_pose_b"))
    names = [envs.ALL_TASKS[i] for i in np.asarray(ids)]
    assert "valve_pose_a" in names and "valve_pose_b" in names
    assert all(envs.TASK_SPECS[n].kind == "inhand" and envs.TASK_SPECS[n].object == "valve"
               for n in names)
    assert relabel.ground_truth_ids("reposition_valve").size == 0
    tid = loop.TASK_IDS
    obj = np.tile(np.array([1, 0, 0, 0, 1, 1, 0, 0, 0, 1], np.float32), (5, 1))
    obj[4] = np.nan  # a format-1 prior row: nothing stored
    batch = {"reward": jnp.full((5,), -7.0),
             "terminal": jnp.zeros((5,), bool),
             "is_prior": jnp.array([False, True, True, True, True]),
             "task_id": jnp.array([tid["valve_pose_b"], tid["valve_pose_a"], tid["tpipe"],
                                   tid["reposition_valve"], tid["valve_pose_a"]]),
             prior.OBJECT_FIELD: jnp.asarray(obj)}
    out, mean = relabel.ground_truth_rewards(fn, batch, ids)
    want_live = float(fn(obj[1, :4], obj[1, 5:9], obj[1, 9], False))
    np.testing.assert_allclose(out["reward"], [-7.0, want_live, -7.0, -7.0, -7.0], atol=1e-6)
    assert abs(want_live + 7.0) > 0.1
    np.testing.assert_allclose(mean, np.mean(out["reward"]), atol=1e-6)
    same, _ = relabel.ground_truth_rewards(None, batch, ids)  # a task with no in-hand reward
    np.testing.assert_array_equal(same["reward"], batch["reward"])


def test_format_1_prior_sources_are_refused(tmp_path):
    """Prior files of format 1 (no object states) ended with RUN_DIR format 2: refused with
    the formats this harness reads, not filled in."""
    path = tmp_path / "buffer-seed0.npz"
    np.savez(path, format_version=1, task="valve_pose_a", valid=np.ones(4, bool))
    with pytest.raises(ValueError, match="prior format 1; allowed: 2"):
        prior.load_sources([path], [0])
