"""The config tree's one home per env field: the fields the training loop reads from `run`
(pixels, image_size, episode_length) reach every env of the run from there, and setting them
in `env` as well is refused before anything runs (a second value would give the env a
length or observation the loop does not use)."""

import pytest

from harness import config as config_lib


def test_run_fields_reach_the_runs_envs():
    cfg = config_lib.build("smoke", "valve_pose_a", {"run.episode_length": 20,
                                                      "run.image_size": 48})
    env = cfg.env_config
    assert (env.episode_length, env.image_size, env.pixels) == (20, 48, True)


@pytest.mark.parametrize("key,value", [("episode_length", 50), ("pixels", False),
                                       ("image_size", 48)])
def test_an_env_copy_of_a_run_field_is_refused(key, value):
    with pytest.raises(ValueError, match=rf"^env\.{key}={value!r}: allowed unset here: set "
                                         rf"run\.{key} \("):
        config_lib.build("smoke", "valve_pose_a", {f"env.{key}": value})
