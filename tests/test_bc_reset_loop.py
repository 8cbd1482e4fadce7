"""The REBOOT loop with appendix F's learned resets (reset.oracle=False): the scripted
expert's demos are collected into RUN_DIR, both BC pick-up policies are trained, every
episode starts with a BC pick-up and the scripted roll, and robot hours count those reset
steps. The oracle mode is what tests/test_train.py runs."""

from __future__ import annotations

import pytest

from envs import demos as demos_lib
from harness import config, train

RESET = {"reset.oracle": False, "reset.demos": [["valve", 2]], "reset.bc.steps": 20,
         "reset.bc.batch_size": 16, "reset.pickup_steps": 6, "reset.roll_steps": 4}


def _check(out, rows):
    assert (out / "DONE").exists()
    valve = demos_lib.load(out / "demos.npz")["objects"]["valve"]
    assert valve["actions"].shape[0] == 2 and valve["actions"].shape[-1] == 19
    last = rows[-1]
    # 6 pick-up + 4 roll control steps before each in-hand episode
    assert last["robot_hours"] * 36_000 == pytest.approx(last["env_step"] + 10 * last["episodes"])


def test_bc_reset_mode_runs_state(tmp_path):
    cfg = config.build("smoke", "valve_pose_a", {**RESET, "run.pixels": False,
                                                 "run.reward": "ground_truth",
                                                 "env.privileged": True})
    out = tmp_path / "bc_state"
    _check(out, train.train(cfg, out))


@pytest.mark.slow
def test_bc_reset_mode_runs_pixels(tmp_path):
    """Pixels + VICE: a second full set of compiles incl. the pick-up env's cameras
    (minutes on a CPU; REBOOT_SLOW=1)."""
    cfg = config.build("smoke", "valve_pose_a", RESET)
    out = tmp_path / "bc_pixels"
    _check(out, train.train(cfg, out))
