"""RLPD solves a tiny analytic task: a 2-D point mass that must reach the origin.

The env is pure JAX and lives here (algos never sees `envs`). Env step, replay add, mixed
sampling (empty prior buffer: the online-only fallback) and the UTD update run inside one
jitted `lax.scan` chunk. A broken agent (no learning, wrong signs, a dead actor) stays near
the random policy's return, far below the threshold.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from algos import replay, rlpd

E, T, SPEED = 4, 15, 0.2  # envs, episode length, max displacement per step
CFG = rlpd.RLPDConfig(hidden=(64, 64), batch_size=64, utd=2, discount=0.9,
                      actor_lr=1e-3, critic_lr=1e-3, temp_lr=1e-3)
SPEC = {"state": jax.ShapeDtypeStruct((2,), jnp.float32)}


def env_step(pos, action):
    new = jnp.clip(pos + SPEED * action, -1.5, 1.5)
    return new, -jnp.linalg.norm(new, axis=-1)


def episode_return(policy, starts):
    """Sum of rewards over T steps from each start, for `policy(pos) -> action`."""
    def body(pos, _):
        pos, r = env_step(pos, policy(pos))
        return pos, r
    return jax.lax.scan(body, starts, None, length=T)[1].sum(0)


def test_rlpd_reaches_goal_point_mass():
    agent = rlpd.make_rlpd(CFG, SPEC, 2)
    example = {"obs": {"state": jnp.zeros((2,))}, "action": jnp.zeros((2,)),
               "reward": jnp.zeros(()), "terminal": jnp.zeros((), bool)}
    online = replay.make_buffer(4096, example, num_envs=E)
    prior = replay.make_prior_buffer(8, example, num_envs=1)
    sample = replay.make_mixed_sampler(online, prior, CFG.batch_size, 0.5, CFG.utd)

    def body(carry, _):
        st, buf, prior_st, pos, t, key = carry
        key, ka, kr, ks, ku = jax.random.split(key, 5)
        obs = {"state": pos}
        a = agent.act(st, obs, ka)
        new, r = env_step(pos, a)
        t = t + 1
        last = t >= T
        buf = online.add(buf, {"obs": obs, "next_obs": {"state": new}, "action": a,
                               "reward": r, "terminal": jnp.zeros((E,), bool), "last": last})
        pos = jnp.where(last[:, None], jax.random.uniform(kr, (E, 2), minval=-1, maxval=1), new)
        t = jnp.where(last, 0, t)
        st, m = agent.update(st, sample(buf, prior_st, ks), ku)
        return (st, buf, prior_st, pos, t, key), m["critic_loss"]

    @jax.jit
    def chunk(carry):
        return jax.lax.scan(body, carry, None, length=250)

    key = jax.random.key(0)
    st = agent.init(key)
    carry = (st, online.init(), prior.init(),
             jax.random.uniform(jax.random.key(1), (E, 2), minval=-1, maxval=1),
             jnp.zeros((E,), jnp.int32), jax.random.key(2))
    for _ in range(3):  # 3 x 250 x 4 = 3000 env steps
        carry, losses = chunk(carry)
    assert np.isfinite(np.asarray(losses)).all()
    st = carry[0]

    starts = jax.random.uniform(jax.random.key(3), (64, 2), minval=-1, maxval=1)
    learned = float(jax.jit(lambda s: episode_return(
        lambda p: agent.act(s, {"state": p}, None, deterministic=True), starts).mean())(st))
    rand = float(jax.jit(lambda k: episode_return(
        lambda p: jax.random.uniform(jax.random.fold_in(k, jnp.sum(p * 1e3).astype(jnp.int32)),
                                     p.shape, minval=-1, maxval=1), starts).mean())(
        jax.random.key(4)))
    # greedy straight-line control is near optimal (~ -1.1), random ~ -13; a learned policy
    # must close most of that gap (RLPD reaches ~ -2.9 here)
    greedy = float(episode_return(lambda p: -jnp.clip(p / SPEED, -1, 1), starts).mean())
    print(f"learned {learned:.2f} random {rand:.2f} greedy {greedy:.2f}")
    assert learned > rand + 0.6 * (greedy - rand), (learned, rand, greedy)
