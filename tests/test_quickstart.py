"""`reboot quickstart`'s curve: the tiny figure-5a sweep, its floors and its report."""

from __future__ import annotations

import json

import pytest

import sweeps
from harness import quickstart, sweep


def test_the_curve_sweep_is_a_valid_plan(tmp_path):
    """Checked in CI without running it: the configs build, the prior size fits, and the
    from-scratch pose B run is fused into the REBOOT run's program."""
    steps = sweep.plan(sweeps.load(quickstart.CURVE_SWEEP), tmp_path, "smoke",
                       seeds=quickstart.CURVE_SEEDS, sets=quickstart.CURVE_SETS,
                       only=quickstart.CURVE_RUNS, init_transitions=quickstart.CURVE_PRIOR)
    assert [s.name for s in steps] == ["pose_a", "pose_b_reboot"]
    assert steps[1].scratch_run == "pose_b_scratch" and steps[1].init_transitions == 300
    assert all(s.cfg.run.total_env_steps == 200 and not s.cfg.run.pixels for s in steps)


@pytest.mark.slow
def test_quickstart_draws_a_curve_with_its_floors(tmp_path):
    """The whole curve step (two training programs compile: minutes on 2 cores;
    REBOOT_SLOW=1), then again: everything is there, so it only redraws."""
    got = quickstart.curve(tmp_path, log=lambda s: None)
    assert got["figure"].stat().st_size > 0 and got["report"].exists()
    rows = [json.loads(line) for line in
            (tmp_path / "sweep" / "results.jsonl").read_text().splitlines()]
    assert {r["run"] for r in rows} == {"pose_a", "pose_b_reboot", "pose_b_scratch"}
    assert max(r["env_step"] for r in rows) >= 200
    text = got["report"].read_text()
    assert "hold (valve_pose_b)" in text and "random (valve_pose_b)" in text
    assert "prior_beats_scratch" in (got["report"].parent / "claims.json").read_text()
    again = quickstart.curve(tmp_path, log=lambda s: None)
    assert again["figure"] == got["figure"]


def test_a_prior_ring_too_small_is_refused_before_training(tmp_path):
    with pytest.raises(ValueError, match=r"run.prior_capacity=128 cannot hold "
                                         r"init_transitions=300 \(at least 301 slots"):
        sweep.plan(sweeps.load(quickstart.CURVE_SWEEP), tmp_path, "smoke",
                   seeds=quickstart.CURVE_SEEDS,
                   sets={**quickstart.CURVE_SETS, "run.prior_capacity": 128},
                   only=quickstart.CURVE_RUNS, init_transitions=quickstart.CURVE_PRIOR)
