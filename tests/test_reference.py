"""Reference levels (`reboot reference`): the training evaluation's scores of policies that
learn nothing, checked against a plain rollout of the same starts."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from harness import cli, reference

L = 4  # control steps an episode: long enough for the hold/random actions to differ


@pytest.fixture(scope="module")
def levels():
    return reference.reference_levels("valve_pose_a", episodes=4, seed=3, episode_length=L)


def test_levels_match_a_plain_rollout_of_the_same_starts(levels):
    """The hold policy's success (read on the last step) and return (summed until the
    episode ends) as a loop of env.step computes them from the same four starts."""
    env = envs.make("valve_pose_a", episode_length=L)
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(3), 0), 4)
    state = jax.vmap(env.reset)(keys)
    hold = jnp.broadcast_to(jnp.asarray(env.hold_action()), (4, env.action_size))
    step = jax.jit(jax.vmap(env.step))
    ret, alive = np.zeros(4), np.ones(4)
    for _ in range(L):
        state = step(state, hold)
        ret += np.asarray(state.reward) * alive
        alive *= 1.0 - np.asarray(state.done)
    success = np.asarray(state.metrics["success"]) * alive
    got = levels["policies"]["hold"]
    assert got["success"] == pytest.approx(success.mean())
    assert got["return"] == pytest.approx(ret.mean(), rel=1e-4, abs=1e-4)
    assert levels["episodes"] == 4 and levels["episode_length"] == L
    assert set(levels["reward_scales"]) == {"orientation", "progress", "success", "drop"}
    # random actions move the fingers away from the cup: the scores differ
    assert levels["policies"]["random"]["return"] != pytest.approx(got["return"], abs=1e-3)
    for v in levels["policies"].values():
        assert 0.0 <= v["success"] <= 1.0 and v["return_stderr"] is None  # one batch
        assert v["success_stderr"] == pytest.approx(
            np.sqrt(v["success"] * (1 - v["success"]) / 4))


def test_cli_writes_without_overwriting_and_refuses_bad_input(tmp_path, capsys, monkeypatch,
                                                              levels):
    monkeypatch.setattr(reference, "reference_levels", lambda *a, **k: levels)
    out = tmp_path / "ref.json"
    for _ in range(2):
        assert cli.main(["reference", "--task", "valve_pose_a", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["policies"].keys() == {"hold", "random"}
    assert (tmp_path / "ref-2.json").exists()  # the first file stays
    assert "hold" in capsys.readouterr().out
    monkeypatch.undo()
    assert cli.main(["reference", "--task", "valve_pose_a", "--episodes", "0",
                     "--out", str(tmp_path / "bad.json")]) == 2
    assert "episodes=0; allowed: an integer >= 1" in capsys.readouterr().err
    assert cli.main(["reference", "--task", "valve_pose_a", "--set", "bogus=1",
                     "--out", str(tmp_path / "bad.json")]) == 2
    assert "bogus" in capsys.readouterr().err
    assert not (tmp_path / "bad.json").exists()
