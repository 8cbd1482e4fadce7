"""The scripted pick-up expert lifts every object from random table starts (batched MJX)."""

import numpy as np
import pytest

from envs.expert_rollout import EXPERT_STEPS, run_expert

STARTS = 12
THRESHOLD = {"pickup_valve": 0.8, "pickup_tpipe": 0.8, "pickup_football": 0.6}


# the valve in CI; the other objects (~45 s each on 2 cores) with REBOOT_SLOW=1
@pytest.mark.parametrize("task", [t if t == "pickup_valve" else pytest.param(
    t, marks=pytest.mark.slow) for t in sorted(THRESHOLD)])
def test_expert_picks_up(task):
    final, (obs, actions, success) = run_expert(task, STARTS, seed=0)
    success = np.asarray(success)
    assert success.shape == (EXPERT_STEPS, STARTS)
    assert not success[0].any(), "object on the table must not count as picked up"
    rate = success[-1].mean()
    print(f"{task}: {rate:.2f} over {STARTS} starts")
    assert rate >= THRESHOLD[task]
    a = np.asarray(actions)
    assert a.shape == (EXPERT_STEPS, STARTS, 19) and np.abs(a).max() <= 1.0
    # held, not balanced: the object stays lifted over the last second of the episode
    assert success[-10:].all(axis=0).mean() >= THRESHOLD[task]
    assert np.asarray(final.metrics["nan_reset"]).sum() == 0


def test_c_mujoco_reference_agrees():
    """The same controller in C MuJoCo (envs.expert.evaluate_mujoco, the tuning harness)."""
    from envs import expert
    for obj, task in (("valve", "pickup_valve"), ("football", "pickup_football")):
        assert expert.evaluate_mujoco(obj, range(4)) >= THRESHOLD[task]
