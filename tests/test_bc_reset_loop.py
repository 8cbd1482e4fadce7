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


@pytest.mark.slow
def test_bc_reset_mode_runs_state(tmp_path):
    """Two seeds, whose barely trained pick-ups drop the object at different times: each
    seed is evaluated once it has taken its eval_every env steps (not after a fixed number
    of episodes), the one that gets there first waiting for the other. Four to five minutes
    on 2 cores (demos, BC training, the pick-up env's compile): REBOOT_SLOW=1. In CI the BC
    reset iteration is traced by tests/test_envs_per_seed.py and the reset policies are
    trained and scored by tests/test_bc.py."""
    cfg = config.build("smoke", "valve_pose_a", {**RESET, "run.pixels": False,
                                                 "run.reward": "ground_truth",
                                                 "env.privileged": True, "run.seeds": 2})
    out = tmp_path / "bc_state"
    rows = train.train(cfg, out)
    _check(out, rows)
    r = cfg.run
    for row in rows:
        mark = min((row["chunk"] + 1) * r.eval_every, r.total_env_steps)
        assert mark <= row["env_step"] < mark + r.episode_length, row
        assert row["robot_hours"] * 36_000 == pytest.approx(row["env_step"]
                                                            + 10 * row["episodes"])
    # drops happened, so some chunk took a seed more episodes than eval_every / L: the
    # case the env-step schedule exists for
    per_chunk = r.eval_every // r.episode_length
    assert any(row["episodes"] > (row["chunk"] + 1) * per_chunk for row in rows), rows


@pytest.mark.slow
def test_bc_reset_mode_runs_pixels(tmp_path):
    """Pixels + VICE: a second full set of compiles incl. the pick-up env's cameras
    (minutes on a CPU; REBOOT_SLOW=1)."""
    cfg = config.build("smoke", "valve_pose_a", RESET)
    out = tmp_path / "bc_pixels"
    _check(out, train.train(cfg, out))
