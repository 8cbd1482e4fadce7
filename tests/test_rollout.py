"""envs/rollout.py, the one batched rollout, on a counter env whose episode ends are known in
advance (no MJX compile): stepping order, in-place restarts, holding ended envs and stopping
once every episode has ended. The MJX callers (demos, expert, goals, evaluation, value check)
keep their own tests; moving them onto this module changed none of their numbers (checked
bit for bit against the loops it replaced, 2026-12-24)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import rollout


class S(NamedTuple):
    pos: jax.Array    # float position, moved by the action
    t: jax.Array      # steps since reset
    limit: jax.Array  # the episode ends (done) on the step t reaches it
    done: jax.Array


class Counter:
    action_size = 1

    def reset(self, key):
        limit = jax.random.randint(key, (), 2, 6)
        return S(jnp.zeros(()), jnp.zeros((), jnp.int32), limit, jnp.zeros(()))

    def step(self, s, action):
        t = s.t + 1
        return S(s.pos + action[0], t, s.limit, (t >= s.limit).astype(jnp.float32))


ENV = Counter()
N = 4


def _states(key=0):
    return rollout.reset(ENV, jax.random.PRNGKey(key), N)


def ones(s, x):
    return jnp.ones((N, 1)), None


def test_rollout_steps_as_a_python_loop_and_records_before_and_after():
    s0 = _states()
    final, (before, after, xs) = rollout.rollout(
        ENV, lambda s, x: (jnp.full((N, 1), x), None), s0, jnp.arange(1.0, 6.0),
        lambda s, a, aux, nxt, x: (s.pos, nxt.pos, x))
    s = s0
    for k, x in enumerate(range(1, 6)):
        np.testing.assert_array_equal(before[k], s.pos)
        s = jax.vmap(ENV.step)(s, jnp.full((N, 1), float(x)))
        np.testing.assert_array_equal(after[k], s.pos)
    np.testing.assert_array_equal(final.pos, np.full(N, 15.0))  # "run": steps on past done
    np.testing.assert_array_equal(xs, np.arange(1.0, 6.0))


def test_restart_starts_an_ended_env_again_from_its_first_state():
    first = _states()
    limits = np.asarray(first.limit)
    final, (t_after, done) = rollout.rollout(
        ENV, ones, first, length=7, record=lambda s, a, aux, nxt, x: (nxt.t, nxt.done),
        ended="restart", first=first)
    # each env runs episodes of `limit` steps back to back; the record sees the ending step
    for i, lim in enumerate(limits):
        expect_t = [(k % lim) + 1 for k in range(7)]
        np.testing.assert_array_equal(np.asarray(t_after)[:, i], expect_t)
        np.testing.assert_array_equal(np.asarray(done)[:, i] > 0,
                                      [(k + 1) % lim == 0 for k in range(7)])
        assert int(final.t[i]) == 7 % lim


def test_episodes_hold_ended_envs_and_stop_when_all_have_ended():
    s0 = _states(3)
    limits = np.asarray(s0.limit)

    def add(sums, s, a, aux, nxt, alive):
        return sums + alive.astype(jnp.int32)

    t, final, steps = jax.jit(lambda s: rollout.episodes(
        ENV, ones, s, 10, add, jnp.zeros((N,), jnp.int32), jnp.arange(N)))(s0)
    assert int(t) == limits.max()  # not the 10 allowed
    np.testing.assert_array_equal(steps, limits)  # the ending step counts, none after it
    np.testing.assert_array_equal(final.pos, limits.astype(np.float32))  # held at the end
    t, _, _ = rollout.episodes(ENV, ones, s0, 2, add, jnp.zeros((N,), jnp.int32),
                               jnp.arange(N))
    assert int(t) == 2  # the length caps it


def test_bad_settings_are_refused_in_one_line():
    with pytest.raises(ValueError, match="ended='hold'; allowed: run, restart"):
        rollout.rollout(ENV, ones, _states(), length=2, ended="hold")
    with pytest.raises(ValueError, match="first: a state is needed"):
        rollout.rollout(ENV, ones, _states(), length=2, ended="restart")
    with pytest.raises(ValueError, match="num_envs=0"):
        rollout.make_random_rollout(ENV, 0, 3)
