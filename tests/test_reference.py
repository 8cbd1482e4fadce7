"""Reference levels (`reboot reference`): the training evaluation's scores of policies that
learn nothing, checked against a plain rollout of the same starts."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from harness import cli
from harness.checks import reference

L = 4  # control steps an episode: long enough for the hold/random actions to differ


@pytest.fixture(scope="module")
def levels():
    return reference.reference_levels("valve_pose_a", episodes=4, seed=3, episode_length=L)


def test_levels_match_a_plain_rollout_of_the_same_starts(levels):
    """Each policy's success (read on the last step) and return (summed until the episode
    ends) as a loop of env.step computes them from the same four starts: hold with its
    fixed action, random with a fresh uniform draw every step (the key of step t is the
    episode batch's key folded with t)."""
    env = envs.make("valve_pose_a", episode_length=L)
    key = jax.random.fold_in(jax.random.PRNGKey(3), 0)
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    hold = jnp.broadcast_to(jnp.asarray(env.hold_action()), (4, env.action_size))
    policies = {"hold": lambda t: hold,
                "random": lambda t: jax.random.uniform(jax.random.fold_in(key, t),
                                                       (4, env.action_size), minval=-1.0,
                                                       maxval=1.0)}
    for name, act in policies.items():
        state = reset(jax.random.split(key, 4))
        ret, alive = np.zeros(4), np.ones(4)
        for t in range(L):
            state = step(state, act(t))
            ret += np.asarray(state.reward) * alive
            alive *= 1.0 - np.asarray(state.done)
        got = levels["policies"][name]
        assert got["success"] == pytest.approx((np.asarray(state.metrics["success"])
                                                * alive).mean()), name
        # float rounding differs between the vmapped loop and this one (random actions
        # shake the valve: 4e-4 relative seen); a wrong key is off by far more
        assert got["return"] == pytest.approx(ret.mean(), rel=2e-3, abs=1e-4), name
    assert levels["episodes"] == 4 and levels["episode_length"] == L
    assert set(levels["reward_scales"]) == {"orientation", "progress", "success", "drop"}
    # random actions move the fingers away from the cup: the scores differ
    assert levels["policies"]["random"]["return"] != pytest.approx(
        levels["policies"]["hold"]["return"], abs=1e-3)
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
