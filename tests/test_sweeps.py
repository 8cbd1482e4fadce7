"""Every sweep spec describes runs the trainer accepts, and its references resolve."""

from __future__ import annotations

import pytest

import sweeps
from harness import config


@pytest.mark.parametrize("name", list(sweeps.SPECS))
def test_spec_runs_are_valid_configs(name):
    spec = sweeps.load(name)
    runs = spec["runs"]
    for run_name, run in runs.items():
        cfg = config.build("paper", run["task"], run.get("set", {}))
        assert cfg.task == run["task"]
        for ref in run.get("prior", []) + ([run["finetune_from"]] if "finetune_from" in run
                                           else []):
            assert ref in runs and ref != run_name, (name, run_name, ref)
        assert not (run.get("prior") and run.get("finetune_from")), (name, run_name)


def test_unknown_spec_lists_allowed():
    with pytest.raises(ValueError, match="fig5_pose_b"):
        sweeps.load("nope")


def test_new_object_priors_follow_section_5():
    """Task transfer: the T-pipe learns with pose A's data only; the football with pose A's
    and the T-pipe run's."""
    runs = sweeps.load("fig5_new_objects")["runs"]
    assert runs["tpipe_reboot"]["prior"] == ["pose_a"]
    assert sorted(runs["football_reboot"]["prior"]) == ["pose_a", "tpipe_reboot"]
    assert runs["tpipe_reboot"]["task"] == "tpipe" and runs["pose_a"]["task"] == "valve_pose_a"
    assert "prior" not in runs["tpipe_scratch"] and "prior" not in runs["football_scratch"]


def test_prior_scaling_takes_nested_prefixes_of_the_generated_goals():
    """1, 2, 4 and 8 earlier tasks: each prior set the first n generated goals (so every set
    holds the smaller ones), the same 60K transitions each, beside pose B from scratch."""
    import envs

    runs = sweeps.load("prior_scaling")["runs"]
    goals = {name: run["task"] for name, run in runs.items() if name.startswith("goal_")}
    assert sorted(goals.values()) == sorted(envs.VALVE_GOAL_TASKS)
    for n in (1, 2, 4, 8):
        run = runs[f"pose_b_prior{n}"]
        assert run["task"] == "valve_pose_b" and run["init_transitions"] == 60_000
        assert [goals[p] for p in run["prior"]] == list(envs.VALVE_GOAL_TASKS[:n])
    assert "prior" not in runs["pose_b_scratch"]
    points = sweeps.load("prior_scaling")["scaling"]["points"]
    assert [x for x, _ in points] == [0, 1, 2, 4, 8] and all(r in runs for _, r in points)
