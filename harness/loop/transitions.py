"""What one control step stores in the replay ring, and what is kept out of it.

A replay row (`transition`) is the step's observation, action, reward, next observation,
terminal and episode-end flags, plus the object's state before and after (for relabelling
prior rows with the new task's ground-truth reward). Non-finite values never reach the ring
or a parameter: rows with one are not stored, updates that meet one are not applied, and
each is counted (`FAULTS`, summed per seed into the results rows).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from harness.prior import OBJECT_FIELD, OBJECT_SIZE

# what the iteration counts of the non-finite values it kept out of the buffers and the
# parameters (per seed, summed over the iteration's steps): physics restarts (the env's
# own), policy actions replaced by the zero action, transitions not stored, agent updates
# not applied (the step's state kept), classifier updates not applied
FAULTS = ("nan_resets", "nonfinite_actions", "nonfinite_transitions", "skipped_updates",
          "skipped_vice_updates")


def example_transition(obs_spec: dict, action_size: int) -> dict:
    return {"obs": {k: jnp.zeros(v.shape, v.dtype) for k, v in obs_spec.items()},
            "action": jnp.zeros((action_size,), jnp.float32),
            "reward": jnp.zeros((), jnp.float32), "terminal": jnp.zeros((), bool),
            OBJECT_FIELD: jnp.zeros((OBJECT_SIZE,), jnp.float32)}


def transition(obs, action: jax.Array, nxt, episode_length: int, objects=None) -> dict:
    """-> the replay row of one control step of E envs (`nxt`: their states after it);
    `objects`: (before, after) `HandEnv.object_state`s `[E, 5]`, stored as `OBJECT_FIELD`.

    A drop (`done`) is terminal. A NaN restart (`metrics["nan_reset"]`, also `done`) is
    not an outcome the policy should learn about: as a terminal row it would be an exit
    worth 0, above any ground-truth episode that does not hold success for long, and its
    next frame is the fresh start the env restarted at. It is stored as a truncation at
    the frame before it instead: `last`, not terminal, next frame = its own frame
    (bootstrap from where the physics broke)."""
    nan = nxt.metrics["nan_reset"] > 0
    ended = nxt.done > 0
    next_obs = jax.tree.map(
        lambda before, after: jnp.where(nan.reshape(nan.shape + (1,) * (after.ndim - 1)),
                                        before, after), obs, nxt.obs)
    row = {"obs": obs, "next_obs": next_obs, "action": action, "reward": nxt.reward,
           "terminal": ended & ~nan, "last": ended | (nxt.info["t"] >= episode_length)}
    if objects is not None:
        before, after = objects
        after = jnp.where(nan[:, None], before, after)
        row[OBJECT_FIELD] = jnp.concatenate([before, after], axis=-1)
    return row


def keep_if_finite(new, old):
    """-> (`new` if every float leaf of it is finite, else `old`; whether it was): an
    update that met a NaN or inf (in a batch, a loss, a gradient) is not applied."""
    leaves = [x for x in jax.tree.leaves(new) if jnp.issubdtype(x.dtype, jnp.inexact)]
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves \
        else jnp.ones((), bool)
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old), ok


def finite_rows(row: dict) -> jax.Array:
    """-> [E] whether every float value of each env's replay row is finite."""
    ok = None
    for x in jax.tree.leaves(row):
        if jnp.issubdtype(x.dtype, jnp.inexact):
            f = jnp.all(jnp.isfinite(x).reshape(x.shape[0], -1), axis=-1)
            ok = f if ok is None else ok & f
    return ok


def no_faults() -> dict:
    return {k: jnp.zeros((), jnp.float32) for k in FAULTS if k != "skipped_vice_updates"}


def add_faults(sums: dict, step: dict) -> dict:
    return {k: sums[k] + step[k] for k in sums}
