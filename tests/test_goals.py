"""Goal images: the appendix-E procedure yields in-pose images with ground-truth labels."""

import numpy as np
import pytest

from envs import goals
from harness import cli


def test_goal_images_written_with_labels(tmp_path, capsys):
    assert cli.main(["goals", "--task", "tpipe", "--out", str(tmp_path), "--num", "3",
                     "--size", "32"]) == 0
    data = np.load(tmp_path / "goals-tpipe.npz")
    assert int(data["format_version"]) == 1 and str(data["task"]) == "tpipe"
    for cam in ("overhead", "palm"):
        assert data[cam].shape == (3, 32, 32, 3) and data[cam].dtype == np.uint8
        assert data[cam].std() > 5  # a real picture, not a constant frame
    # placed in the goal pose and only jiggled: the stem still points at the robot
    assert (data["angle_error"] < 20).all()
    assert data["in_palm"].all()
    assert (data["success"] == ((data["angle_error"] <= 5) & data["in_palm"])).all()
    assert (tmp_path / "goals-tpipe.png").stat().st_size > 0
    assert "satisfy the success criterion" in capsys.readouterr().out


def test_goal_images_with_wider_finger_motion(tmp_path, capsys):
    """--finger-scale (a run's run.goal_finger_scale): the same seed's fingers move more
    about the cage, so the pictures differ from the default's; out of 0..1, refused."""
    assert cli.main(["goals", "--task", "tpipe", "--out", str(tmp_path), "--num", "3",
                     "--size", "32", "--finger-scale", "0.6"]) == 0
    wide, default = np.load(tmp_path / "goals-tpipe.npz"), goals.collect("tpipe", 3, 32)
    assert np.abs(wide["palm"].astype(int) - default["palm"]).max() > 0
    assert wide["in_palm"].all()
    assert cli.main(["goals", "--task", "tpipe", "--out", str(tmp_path / "no"),
                     "--finger-scale", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "reboot goals: --finger-scale=2.0; allowed: 0..1"
    assert not (tmp_path / "no").exists()


def test_goal_images_refuse_bad_size(tmp_path, capsys):
    assert cli.main(["goals", "--task", "tpipe", "--out", str(tmp_path), "--size", "8"]) == 2
    assert "image_size" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_goal_images_refuse_bad_render_method():
    with pytest.raises(ValueError, match="render_method='scan'; allowed: reduce, loop"):
        goals.collect("tpipe", 1, 32, render_method="scan")
