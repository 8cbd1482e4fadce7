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
