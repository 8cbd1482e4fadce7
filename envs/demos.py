"""Reset demonstrations (appendix F): the scripted pick-up expert stands in for the paper's
3-D-mouse teleoperation. 160 valve demos + 30 for each further object, 220 in all.

Format (what `collect` returns, `save` writes and `load` reads)::

    {"meta": {"version", "pixels", "privileged", "image_size", "steps", "objects"},
     "objects": {name: {"obs": {"state": [N, T, D - 19] f32, "phase": [N, T, 33] f32,
                                ["overhead", "palm": [N, T, H, W, 3] u8]},
                        "actions": [N, T, 19] f32, "success": [N, T] bool,
                        "object_id": int (index in scene.OBJECTS)}}}

`obs[:, t]` is what the policy saw *before* `actions[:, t]` (BC needs that pairing; the
env's own rollout records the observation after the step), in the reset policy's view
(`policy_obs`): the env's observation with two changes.
  * `phase`, the time since the reset began, is added (t / PHASE_HORIZON and its sin/cos
    at 16 harmonics): the expert is open-loop in time (descend, sweep and fist start at
    fixed steps), so without a clock a BC policy cannot tell "hovering, about to descend"
    from "hovering, still centring" (a real reset policy knows its own clock too). The
    harmonics let an MLP resolve single control steps; with the scalar alone it blurred the
    descent over +-8 steps (measured on 40 valve demos: 0.94 of BC pick-ups succeed with the
    harmonics, 0.25 without).
  * the previous action is cut out of `state`: with it, BC learns to copy its last action
    (the expert's finger targets are piecewise constant), and in closed loop its own small
    errors feed back through that input and blow up (measured: training MSE 0.001, yet
    0/32 valve pick-ups, the fingers slamming shut at t = 5).

Demos are recorded DART-style: the env executes the expert's action plus Gaussian noise
(std `noise`), the label is the expert's clean action. A scripted expert is far more
repeatable than a human teleoperator: its demos trace one thin tube of states (finger
joints at a given t agree across demos to ~0.001 rad), so a BC policy's first small error
puts it where it has never seen a label, and it drifts off. The noise widens the tube
with the corrections the expert would make (40 valve demos, 16 BC pick-ups: 0.56 succeed
from noise-free demos, 0.94 with noise 0.1 or 0.2; at 0.3 the noisy expert itself fails
most pick-ups).

Pick-up observations hold no object pose unless `privileged=True`, so BC must localise the
object from the cameras (the paper's setting). With `pixels=False` the demos are recorded
with `privileged=True` so state-only BC is still meaningful; `meta` records which.
"""

from __future__ import annotations

import functools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import batching, expert, rollout, scene
from envs.expert_rollout import expert_policy

FORMAT_VERSION = 2
PHASE_HORIZON = expert.N_STEPS  # phase = t / 70: 1.0 when the expert's lift is done
PHASE_FREQS = 16
PAPER_COUNTS = {"valve": 160, "tpipe": 30, "football": 30}
DEFAULT_NOISE = 0.1  # std of the executed-action noise while recording (see module doc)


# obs["state"] layout (envs/env.py `_obs`): 16 finger joints, wrist x/y/z, sin/cos roll,
# the previous action (19 in pick-up tasks), then the privileged object terms if any.
PREV_ACTION = slice(21, 21 + 19)


def policy_obs(obs: dict, t) -> dict:
    """The reset policy's view of a pick-up observation (see module doc): previous action
    removed from `state`, reset clock `phase` added. Works batched (leading axes)."""
    state = obs["state"]
    state = jnp.concatenate([state[..., :PREV_ACTION.start], state[..., PREV_ACTION.stop:]],
                            axis=-1)
    return {**obs, "state": state, "phase": phase_features(t)}


def phase_features(t) -> jax.Array:
    """[..., 1 + 2 * PHASE_FREQS]: t / PHASE_HORIZON and sin/cos of it at PHASE_FREQS
    harmonics (periods down to ~4 control steps)."""
    x = jnp.asarray(t, jnp.float32)[..., None] / PHASE_HORIZON
    k = jnp.arange(1, PHASE_FREQS + 1, dtype=jnp.float32)
    ang = 2.0 * jnp.pi * x * k
    return jnp.concatenate([x, jnp.sin(ang), jnp.cos(ang)], axis=-1)


@functools.lru_cache(maxsize=None)
def _program(task: str, num_envs: int, steps: int, noise: float, overrides: tuple):
    """Jitted batched expert rollout recording (obs before the action, the expert's action,
    success). With noise > 0 the env executes expert + N(0, noise^2) (clipped) while the
    label stays the expert's clean action (DART-style)."""
    env = envs.make(task, **dict(overrides))
    expert_action = jax.vmap(expert_policy(env))

    def noisy(state, k):
        action = expert_action(state)
        return jnp.clip(action + noise * jax.random.normal(k, action.shape), -1, 1), action

    def record(state, executed, action, nxt, k):
        return policy_obs(state.obs, state.info["t"]), action, nxt.metrics["success"] > 0.5

    def run(key):
        k_reset, k_noise = jax.random.split(key)
        return rollout.rollout(env, noisy, rollout.reset(env, k_reset, num_envs),
                               jax.random.split(k_noise, steps), record)

    return jax.jit(run)


def select_successes(obs: dict, actions, success, n: int):
    """Time-major rollout arrays ([T, B, ...]) -> the first `n` episodes that end lifted,
    episode-major ([n', T, ...], n' <= n), as numpy."""
    success = np.asarray(success)
    keep = np.flatnonzero(success[-1])[:n]
    take = lambda x: np.swapaxes(np.asarray(x), 0, 1)[keep]
    return jax.tree.map(take, obs), take(actions).astype(np.float32), take(success)


def _concat(parts):
    return jax.tree.map(lambda *xs: np.concatenate(xs, 0), *parts)


def collect(objects: dict | None = None, pixels: bool = True, image_size: int = 64,
            seed: int = 0, noise: float = DEFAULT_NOISE, steps: int = expert.N_STEPS,
            batch: int | None = None, max_rounds: int | None = None, **overrides) -> dict:
    """Run the expert on `pickup_<object>` until N successful episodes per object.

    Starts are over-provisioned (the expert lifts >= 80% of valve/T-pipe and >= 60% of
    football starts, so N / 0.6 + 4 starts usually suffice), run in rounds of at most
    `batch` envs (default: all at once; on a CPU never more than
    `envs.batching.CPU_MAX_BATCH`),
    each with its own seed; rounds continue until N successes, at most `max_rounds`
    (default: twice the rounds planned). Raises if still short."""
    objects = dict(PAPER_COUNTS if objects is None else objects)
    unknown = sorted(set(objects) - set(scene.OBJECTS))
    if unknown:
        raise ValueError(f"objects {unknown}; allowed: {', '.join(scene.OBJECTS)}")
    env_kw = {"pixels": pixels, "image_size": image_size, "privileged": not pixels,
              **overrides}
    out = {}
    for obj, n in objects.items():
        if n < 1:
            raise ValueError(f"objects[{obj!r}]={n}; need >= 1 demos")
        want = int(math.ceil(n / 0.6)) + 4
        size = batching.max_batch(want if batch is None else max(1, min(int(batch), want)))
        rounds = max_rounds or 2 * int(math.ceil(want / size))
        run = _program(f"pickup_{obj}", size, steps, float(noise),
                       tuple(sorted(env_kw.items())))
        parts, have = [], 0
        for r in range(rounds):
            _, (obs, actions, success) = run(jax.random.PRNGKey(seed + 1000 * r))
            part = select_successes(obs, actions, success, n - have)
            parts.append(part)
            have += len(part[1])
            if have >= n:
                break
        if have < n:
            raise RuntimeError(f"{obj}: only {have} of {n} expert pick-ups succeeded in "
                               f"{rounds} rounds of {size}")
        o, a, s = _concat(parts)
        out[obj] = {"obs": o, "actions": a, "success": s,
                    "object_id": scene.OBJECTS.index(obj)}
    meta = {"version": FORMAT_VERSION, "pixels": bool(pixels),
            "privileged": bool(env_kw["privileged"]), "image_size": int(image_size),
            "steps": int(steps), "noise": float(noise),
            "objects": {k: int(v) for k, v in objects.items()},
            "overrides": {k: v for k, v in overrides.items()}}
    return {"meta": meta, "objects": out}


def env_overrides(demos: dict) -> dict:
    """The pick-up env settings the demos were recorded with (a BC policy must run in an
    env that observes the same things)."""
    m = demos["meta"]
    return {"pixels": m["pixels"], "image_size": m["image_size"],
            "privileged": m["privileged"], **m.get("overrides", {})}


def flatten(demos: dict, objects=None) -> dict:
    """-> {"obs": {k: [M, ...]}, "action": [M, 19]}: every step of the named objects' demos
    (all by default), as one BC dataset (numpy; move it to the device once)."""
    names = list(demos["objects"]) if objects is None else list(objects)
    missing = sorted(set(names) - set(demos["objects"]))
    if missing:
        raise ValueError(f"no demos for {missing}; have {sorted(demos['objects'])}")
    parts = []
    for name in names:
        d = demos["objects"][name]
        merge = lambda x: np.asarray(x).reshape((-1,) + np.asarray(x).shape[2:])
        parts.append({"obs": jax.tree.map(merge, d["obs"]), "action": merge(d["actions"])})
    return _concat(parts)


def save(path, demos: dict) -> None:
    """Compressed npz: arrays under "<object>/<field>[/<obs key>]", meta as JSON."""
    flat = {"__meta__": np.array(json.dumps(demos["meta"]))}
    for name, d in demos["objects"].items():
        for k, v in d["obs"].items():
            flat[f"{name}/obs/{k}"] = np.asarray(v)
        flat[f"{name}/actions"] = np.asarray(d["actions"])
        flat[f"{name}/success"] = np.asarray(d["success"])
        flat[f"{name}/object_id"] = np.asarray(d["object_id"])
    np.savez_compressed(path, **flat)


def load(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["__meta__"]))
        if meta.get("version") != FORMAT_VERSION:
            raise ValueError(f"{path}: demo format version {meta.get('version')!r}; this code "
                             f"reads version {FORMAT_VERSION}")
        objects: dict = {}
        for key in z.files:
            if key == "__meta__":
                continue
            name, field, *rest = key.split("/")
            d = objects.setdefault(name, {"obs": {}})
            if field == "obs":
                d["obs"][rest[0]] = z[key]
            elif field == "object_id":
                d["object_id"] = int(z[key])
            else:
                d[field] = z[key]
    return {"meta": meta, "objects": objects}


__all__ = ["FORMAT_VERSION", "PAPER_COUNTS", "PHASE_HORIZON", "PREV_ACTION", "collect",
           "env_overrides", "flatten", "load", "policy_obs", "save", "select_successes"]
