"""REDQ's Q-bias diagnostic (harness.checks.value): soft returns against sums written out by
hand, which steps count, and the command on a run's checkpoint."""

import numpy as np
import pytest

from harness import cli
from harness.checks import value as value_check

G = 0.9  # a discount whose powers are easy to write out


def test_soft_returns_by_hand():
    r = np.array([[1.0], [2.0], [3.0]])
    lp = np.array([[-0.5], [-1.0], [2.0]])  # log pi of the action drawn at each step
    never = np.zeros((3, 1), bool)
    a = 0.1
    # G_2 = 3; G_1 = 2 + 0.9 (0.1 * -2.0 + 3); G_0 = 1 + 0.9 (0.1 * 1.0 + G_1)
    g1 = 2 + G * (-0.2 + 3)
    want = [1 + G * (0.1 + g1), g1, 3.0]
    got = value_check.soft_returns(r, lp, never, a, G)
    np.testing.assert_allclose(got[:, 0], want)
    # without the entropy backup: plain discounted sums
    np.testing.assert_allclose(value_check.soft_returns(r, lp, never, a, G, entropy=False)[:, 0],
                               [1 + G * 2 + G * G * 3, 2 + G * 3, 3])


def test_terminal_and_absorbing_steps():
    r = np.array([[1.0], [-4.0], [7.0]])
    lp = np.array([[0.0], [0.0], [-1.0]])
    drop = np.array([[False], [True], [False]])
    # a drop at step 1 ends the sum there: what follows (7) is not counted
    got = value_check.soft_returns(r, lp, drop, 0.5, G)
    np.testing.assert_allclose(got[:2, 0], [1 + G * (0 - 4), -4])
    # absorbing: the dropped state keeps its reward and the next state's entropy bonus for
    # ever, -4 + 0.9 (-4 + 0.5) / 0.1
    got = value_check.soft_returns(r, lp, drop, 0.5, G, absorbing=True)
    stay = -4 + G * (-4 + 0.5) / (1 - G)
    np.testing.assert_allclose(got[:2, 0], [1 + G * stay, stay])


def test_report_counts_the_steps_an_episode_holds():
    """Three episodes of 4 steps over a training length of 3: one runs through, one drops
    at step 1 (the physics breaks after that, past the episode's end), one has a NaN
    restart while it runs (left out whole); Q is the return plus 1."""
    T, n = 4, 3
    reward = np.full((T, n), -1.0)
    terminal = np.zeros((T, n), bool)
    terminal[1, 1] = True
    nan = np.zeros((T, n), bool)
    nan[2, 2] = nan[3, 1] = True
    g = value_check.soft_returns(reward, np.zeros((T, n)), terminal, 0.0, G)
    arrays = {"reward": reward, "logp": np.zeros((T, n)), "terminal": terminal, "nan": nan,
              "alpha": np.zeros((T, n)), "q": g + 1.0}
    rep = value_check.seed_report(arrays, episode_length=3, discount=G, absorbing=False,
                                  entropy=True)
    assert rep["states"] == 3 + 2  # steps 0-2 of episode 0, steps 0-1 of episode 1
    assert rep["dropped"] == pytest.approx(1 / 3)
    assert rep["bias"] == pytest.approx(1.0)
    kept = np.concatenate([g[:3, 0], g[:2, 1]])
    assert rep["return"] == pytest.approx(kept.mean())
    assert rep["normalized_bias"] == pytest.approx(1.0 / abs(kept.mean()))
    assert rep["correlation"] == pytest.approx(1.0)
    assert rep["return_start"] == pytest.approx(g[0, :2].mean())


def test_exit_speeds_read_the_step_each_episode_left_the_table():
    """Reposition's diagnostic: the object's speed on each off-table episode's ending step
    (a fling is faster than FLING_SPEED), not on any other step."""
    T, n = 4, 4
    terminal = np.zeros((T, n), bool)
    terminal[1, 0] = terminal[2, 1] = terminal[3, 2] = True  # episode 3 runs through
    speed = np.full((T, n), 9.0)  # steps other than the endings must not be read
    speed[1, 0], speed[2, 1], speed[3, 2] = 1.5, 0.1, 0.2
    out = value_check.exit_speeds({"terminal": terminal, "object_speed": speed}, 4)
    assert out == {"exit_speed_median": pytest.approx(0.2), "flung": pytest.approx(1 / 3)}
    # past the training episode's length a termination is not an exit
    out = value_check.exit_speeds({"terminal": terminal, "object_speed": speed}, 3)
    assert out["exit_speed_median"] == pytest.approx(0.8)
    none = value_check.exit_speeds({"terminal": np.zeros((T, n), bool),
                                    "object_speed": speed}, 4)
    assert none == {"exit_speed_median": None, "flung": None}
    assert value_check.exit_speeds({"terminal": terminal}, 4) == {}  # in-hand tasks
    nan = np.zeros((T, n), bool)
    nan[1, 0] = True  # episode 0 ended by a NaN restart, not off the table
    out = value_check.exit_speeds({"terminal": terminal, "nan": nan, "object_speed": speed}, 4)
    assert out == {"exit_speed_median": pytest.approx(0.15), "flung": 0.0}


def test_command_refuses_a_directory_without_a_run(tmp_path, capsys):
    assert cli.main(["value-check", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "config.yaml" in err
