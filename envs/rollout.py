"""The one batched policy rollout: reset, `env.step` under a policy, ended episodes' masks and
in-place restarts.

Demos, the expert, goal images, the benchmarks' random rollouts, the run checks and the
evaluation all step envs through `rollout` (a `scan`, every step's record stacked) or
`episodes` (a `while_loop` that stops once every episode has ended, records summed). Three
loops step on their own, for reasons of their own: the training iteration
(harness/loop/iteration.py), which stores each transition and updates the agent between
steps; the learned pick-up-and-roll reset (harness/loop/resets.py), which writes the wrist
targets into the physics state between steps; and MPPI's planner (harness/checks/mppi.py),
which rolls C MuJoCo, not the MJX env.

A policy is `policy(state, x) -> (action, aux)`: `x` is that step's slice of `xs` (a key, a
step index, or both), `aux` whatever else the policy computed that a record wants (log
probabilities, the expert's clean action), None if nothing. Callers choose how keys are
split, so moving a loop here changes none of its numbers.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from envs.batching import per_lane

ENDED = ("run", "restart")  # what `rollout` does with an env whose episode has ended


def reset(env, key: jax.Array, n: int):
    """`n` fresh episodes of `env`, one per key of `jax.random.split(key, n)`."""
    return jax.vmap(env.reset)(jax.random.split(key, n))


def rows_where(mask: jax.Array, a, b):
    """Per env: `a`'s leaves where `mask` holds, else `b`'s. The mask's axes lead the
    leaves' (`[n]` for n envs, a scalar for one unbatched env); leaves may have any rank."""
    return jax.tree.map(lambda x, y: jnp.where(
        mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y), a, b)


def rollout(env, policy: Callable, state, xs: Any = None, record: Callable | None = None, *,
            length: int | None = None, ended: str = "run", first=None, batched: bool = True):
    """Steps `state` under `policy` once per slice of `xs` (or `length` times when `xs` is
    None) -> (final state, the records stacked on a leading step axis, None without
    `record`).

    `record(state, action, aux, nxt, x)` sees each step's state before and after the action.
    `batched`: `state` has a leading env axis (`env.step` is vmapped); False steps one env,
    for callers that vmap the whole rollout. `ended` says what an env whose `done` is set does
    next: "run" steps on (the env's own behaviour; readers of the records mask by `done`),
    "restart" starts again from `first` (its first state, as Brax's AutoResetWrapper: a new
    reset each time would also render every camera again). `record` sees the step that ended
    an episode before the restart."""
    if ended not in ENDED:
        raise ValueError(f"ended={ended!r}; allowed: {', '.join(ENDED)}")
    if (ended == "restart") != (first is not None):
        raise ValueError("first: a state is needed with ended='restart', and only then")
    step = jax.vmap(env.step) if batched else env.step

    def body(s, x):
        action, aux = policy(s, x)
        nxt = step(s, action)
        out = None if record is None else record(s, action, aux, nxt, x)
        if ended == "restart":
            nxt = rows_where(nxt.done > 0, first, nxt)
        return nxt, out

    return jax.lax.scan(body, state, xs, length=length)


def episodes(env, policy: Callable, state, length: int, add: Callable, sums0, lane,
             axis_name: str | None = None):
    """Runs a batch of episodes to their ends: at most `length` steps, stopping early once
    every one has ended (`done`), with an env that has ended holding its last state ->
    (steps taken, final states, the sums).

    `policy(state, t) -> (action, aux)`; `add(sums, state, action, aux, nxt, alive) -> sums`
    folds each step in (`alive` [n]: the envs whose episode ran into this step; the step
    that ends one is its last alive). `lane`: a per-lane value (a key) the initial carry is
    tied to, so that under a vmap the loop body is traced once (`batching.per_lane`).
    `axis_name`: under a vmap over lanes, the loop runs until every lane's episodes have
    ended (the predicate is the max over that axis: unbatched, so the carry is not selected
    per lane each step)."""
    step = jax.vmap(env.step)

    def body(c):
        t, s, alive, sums = c
        action, aux = policy(s, t)
        nxt = step(s, action)
        sums = add(sums, s, action, aux, nxt, alive)
        return t + 1, rows_where(alive, nxt, s), alive & ~(nxt.done > 0), sums

    def running(c):
        live = jnp.any(c[2]).astype(jnp.int32)
        if axis_name is not None:
            live = jax.lax.pmax(live, axis_name)
        return (c[0] < length) & (live > 0)

    n = jax.tree.leaves(state)[0].shape[0]
    carry = per_lane((state, jnp.ones((n,), bool), sums0), lane)
    t, state, _, sums = jax.lax.while_loop(running, body, (jnp.zeros((), jnp.int32), *carry))
    return t, state, sums


def random_actions(env, batched: bool = True) -> Callable:
    """-> a policy of uniform actions in [-1, 1] whose `x` is the step's key."""
    def policy(s, key):
        shape = (s.done.shape[0], env.action_size) if batched else (env.action_size,)
        return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0), None
    return policy


def make_random_rollout(env, num_envs: int, steps: int) -> Callable:
    """-> jitted `rollout(key) -> summary` over `num_envs` envs for `steps` control steps of
    uniform random actions, an ended env restarting in place from its first state (so the
    physics keeps running the scene a policy would see).

    The summary holds per-step means of `success`, the count of episodes ended, the count of
    NaN resets and, for a pixel env, the mean pixel value: every step's images feed the
    output, so XLA cannot drop the rendering (a loop-carried image that nothing reads is
    dead code, and benchmarks would time physics alone)."""
    for name, v in (("num_envs", num_envs), ("steps", steps)):
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"{name}={v!r}: allowed an int >= 1")
    cams = [k for k in env.observation_size if k != "state"] if isinstance(
        env.observation_size, dict) else []

    def record(s, a, aux, nxt, k):
        pix = sum((jnp.mean(nxt.obs[c], dtype=jnp.float32) for c in cams),
                  jnp.float32(0.0)) / max(len(cams), 1)
        return (nxt.metrics["success"].mean(), (nxt.done > 0).sum(),
                nxt.metrics["nan_reset"].sum(), nxt.reward.mean(), pix)

    def run(key):
        key, k0 = jax.random.split(key)
        first = reset(env, k0, num_envs)
        state, (success, ended, nans, reward, pix) = rollout(
            env, random_actions(env), first, jax.random.split(key, steps), record,
            ended="restart", first=first)
        out = {"success": success.mean(), "episodes_ended": ended.sum(),
               "nan_resets": nans.sum(), "mean_reward": reward.mean(),
               "obs_finite": jnp.all(jnp.isfinite(state.obs["state"]))}
        return {**out, "mean_pixel": pix.mean()} if cams else out

    return jax.jit(run)


__all__ = ["ENDED", "episodes", "make_random_rollout", "random_actions", "reset", "rollout",
           "rows_where"]
