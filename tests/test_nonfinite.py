"""NaN and inf injected into the physics state, the observations, the policy's actions and
the agent's updates never reach the replay buffer or a parameter, and each is counted in
the iteration's metrics (the run's results rows: harness.loop.transitions.FAULTS).

The injections wrap the env and the agent the training loop is built from: the physics
state gets NaN joint positions at one step of each episode, an observation inf at another,
and at random about one action in four is NaN and one update result in four inf.
State-only ground truth, two seeds, one env each: the iteration compiles in about a minute
on a CPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness import config, lanes as lanes_lib
from harness.loop import iteration as loop_lib
from harness.loop.transitions import FAULTS

SEEDS, L = 2, 10
SETS = {"run.pixels": False, "run.reward": "ground_truth", "run.seeds": SEEDS,
        "run.episode_length": L, "run.online_capacity": 8 * L, "run.start_steps": L,
        "run.eval_every": 2 * L, "run.total_env_steps": 4 * L}
P = 0.25


class _FaultyEnv:
    """The env, with NaN joint positions put into the physics state before an episode's
    seventh step and inf into the observation after its third."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        return getattr(self._env, name)

    def step(self, state, action):
        d = state.pipeline_state
        qpos = jnp.where(state.info["t"] == 6, jnp.nan, d.qpos)
        nxt = self._env.step(state.replace(pipeline_state=d.replace(qpos=qpos)), action)
        obs = nxt.obs["state"]
        obs = jnp.where(nxt.info["t"] == 3, obs.at[0].set(jnp.inf), obs)
        return nxt.replace(obs={**nxt.obs, "state": obs})


def _faulty_agent(make):
    def wrapped(*args, **kw):
        agent = make(*args, **kw)

        def act(state, obs, key, deterministic=False):
            a = agent.act(state, obs, key, deterministic)
            nan = jax.random.uniform(jax.random.fold_in(key, 7), a.shape[:1]) < P
            return jnp.where(nan[:, None], jnp.nan, a)

        def update(state, batch, key, hp=None):
            new, m = agent.update(state, batch, key, hp)
            blow = jax.random.uniform(jax.random.fold_in(key, 11)) < P
            actor = jax.tree.map(lambda x: jnp.where(blow, jnp.inf, x), new.actor_params)
            return new.replace(actor_params=actor), m

        return agent._replace(act=act, update=update)
    return wrapped


@pytest.fixture(scope="module")
def faulty_run():
    mp = pytest.MonkeyPatch()
    make_env = loop_lib.envs.make
    mp.setattr(loop_lib.envs, "make", lambda *a, **k: _FaultyEnv(make_env(*a, **k)))
    mp.setattr(loop_lib, "make_rlpd", _faulty_agent(loop_lib.make_rlpd))
    try:
        cfg = config.build("smoke", "valve_pose_a", SETS)
        p = loop_lib.make_programs(cfg, 4, seed_axis=lanes_lib.SEED_AXIS)
        it = jax.jit(jax.vmap(p.iteration, in_axes=lanes_lib.ITERATION_AXES,
                              axis_name=lanes_lib.SEED_AXIS))
        carry = jax.jit(jax.vmap(p.init))(jax.vmap(jax.random.PRNGKey)(np.arange(SEEDS)))
        prior, never = p.prior.init(), jnp.full((SEEDS,), 2**30, jnp.int32)
        ms = []
        for learn in (False, True, True, True):
            carry, m = it(carry, prior, {}, jnp.asarray(learn), {},
                          jnp.zeros((SEEDS,), jnp.int32), never)
            ms.append(jax.tree.map(np.asarray, m))
        return carry, ms
    finally:
        mp.undo()


def test_nothing_nonfinite_is_stored(faulty_run):
    carry, ms = faulty_run
    ring = carry.online
    valid = np.asarray(ring.valid)
    assert valid.sum() > 0
    for name, x in jax.tree_util.tree_leaves_with_path(ring.data):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating):
            assert np.isfinite(x[valid]).all(), jax.tree_util.keystr(name)
    stored = valid.sum(axis=(1, 2)) if valid.ndim == 3 else valid.sum(axis=-1)
    taken = sum(m["episode_steps"] for m in ms)
    dropped = sum(m["nonfinite_transitions"] for m in ms)
    # every step is a stored row or a counted drop (the ring has room for all of them)
    np.testing.assert_array_equal(stored, taken - dropped)


def test_no_parameter_is_nonfinite(faulty_run):
    carry, _ = faulty_run
    for name, x in jax.tree_util.tree_leaves_with_path(carry.agent):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating):
            assert np.isfinite(x).all(), jax.tree_util.keystr(name)


def test_each_injection_is_counted(faulty_run):
    _, ms = faulty_run
    total = {k: sum(m[k] for m in ms) for k in FAULTS}
    for k in ("nan_resets", "nonfinite_actions", "nonfinite_transitions", "skipped_updates"):
        assert (total[k] > 0).all(), (k, total[k])
    assert (total["skipped_vice_updates"] == 0).all()  # ground truth: no classifier
    # warm-up: random actions, no updates; learning iterations: about P of the updates
    # (one a step) are not applied
    assert (ms[0]["skipped_updates"] == 0).all() and (ms[0]["nonfinite_actions"] == 0).all()
    steps = sum(m["episode_steps"] for m in ms[1:])
    assert ((total["skipped_updates"] > 0.05 * steps)
            & (total["skipped_updates"] < 0.6 * steps)).all(), (total, steps)
