"""Prior data for buffer initialisation: earlier runs' saved buffers -> one prior buffer.

A run saves its online buffer (`buffer-seed<k>.npz`) with the reward each transition keeps
as prior data: for a VICE run the run's own final classifier's log p(goal | next obs) (the
paper computes these before the next task starts, and other objects' data keeps them), for a
ground-truth run the env reward.

`N` transitions are drawn uniformly without replacement over all sources. Each drawn
transition needs its next frame, which lives in the following slot, so the prior ring holds
the union of the drawn slots and their successors, in chronological order: a slot is valid
(sampleable) exactly when it was drawn, and its next frame is the next slot. Frames are stored
at most twice (density-dependent: all transitions of a source cost one extra frame per
episode, as in the online ring).
"""

from __future__ import annotations

import pathlib

import jax.numpy as jnp
import numpy as np

from algos import replay
from harness import atomic


def chronological(state: dict) -> np.ndarray:
    """Slot order oldest -> newest for one ring row, ending in the newest frame-only slot:
    that is `ptr` after an ordinary add (its tentative next frame), `ptr - 1` after an
    episode's last step (the final frame; `ptr` then holds the oldest data)."""
    C, ptr = state["valid"].shape[0], int(state["ptr"])
    start = ptr + 1 if state["valid"][(ptr - 1) % C] else ptr
    return (np.arange(C) + start) % C


def load_sources(paths, task_ids) -> list[dict]:
    """Each `.npz` written by `save_source` -> dict of numpy arrays (one ring row)."""
    out = []
    for path, tid in zip(paths, task_ids):
        with np.load(path) as f:
            if int(f["format_version"]) not in READABLE_FORMATS:
                raise ValueError(f"{path}: prior format {int(f['format_version'])}; allowed: "
                                 f"{', '.join(map(str, READABLE_FORMATS))}")
            d = {k: f[k] for k in f.files}
        d["task_id"] = np.full(d["valid"].shape, tid, np.int32)
        out.append(d)
    return out


# 2: each transition also keeps the object's state before and after it (OBJECT_FIELD)
FORMAT_VERSION = 2
READABLE_FORMATS = (2,)  # 1 (no object states) ended with RUN_DIR format 2
# the replay field of the object's state before and after each step (5 + 5:
# `HandEnv.object_state`), from which a ground-truth run rewards same-object rows anew
OBJECT_FIELD = "object"
OBJECT_SIZE = 10  # before and after: 5 + 5


def save_source(path, state: replay.BufferState, seed_index: int, rewards: np.ndarray,
                task: str, row: int = 0) -> pathlib.Path:
    """One ring row (env `row`) of one seed's online buffer (vmapped state) with its static
    rewards -> compressed npz. Keys: obs/<name>, action, reward, terminal, valid, ptr."""
    path = pathlib.Path(path)
    take = lambda x: np.asarray(x[seed_index, row])
    arrays = {f"obs/{k}": take(v) for k, v in state.data["obs"].items()}
    arrays.update(action=take(state.data["action"]), terminal=take(state.data["terminal"]),
                  reward=np.asarray(rewards, np.float32), valid=take(state.valid),
                  ptr=np.asarray(state.ptr[seed_index, row]))
    if OBJECT_FIELD in state.data:
        arrays[OBJECT_FIELD] = take(state.data[OBJECT_FIELD])
    return atomic.replace_with(path, lambda tmp: np.savez_compressed(
        tmp, format_version=FORMAT_VERSION, task=task, **arrays))


def build_prior(sources: list[dict], num_transitions: int | None, seed: int = 0,
                capacity: int = 0):
    """-> prior BufferState with leaves [1, C, ...] holding `num_transitions` (None = all)
    transitions drawn uniformly from `sources`; C = `capacity` (padded with empty slots),
    or with 0 the slots needed rounded up to a multiple of 1,024."""
    return build_groups([(sources, num_transitions)], seed, capacity)


def build_groups(groups: list[tuple[list[dict], int | None]], seed: int = 0,
                 capacity: int = 0):
    """`build_prior` for several prior data side by side in one ring: group g's rows (its
    sources, its transition count, drawn as `build_prior` alone draws them) carry
    `source` g, so a lane reading group g (`replay.of_source`) samples what a run with
    only that prior data samples."""
    parts = [_draw(src, n, np.random.default_rng(seed)) for src, n in groups]
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    arrays["source"] = np.concatenate([np.full(len(p["valid"]), g, np.int32)
                                       for g, p in enumerate(parts)])
    used = len(arrays["valid"])
    n = sum(int(p["valid"].sum()) for p in parts)
    C = capacity or -(-used // 1024) * 1024
    if used > C:
        raise ValueError(f"run.prior_capacity={capacity}: {n} prior transitions need {used} "
                         f"slots; allowed: 0 (sized to the data) or >= {used}")
    pad = C - used  # empty, never-sampled slots
    arrays = {k: np.concatenate([v, np.zeros((pad,) + v.shape[1:], v.dtype)])
              for k, v in arrays.items()}
    obs = {k.split("/", 1)[1]: jnp.asarray(v)[None] for k, v in arrays.items()
           if k.startswith("obs/")}
    data = {"obs": obs, "action": jnp.asarray(arrays["action"])[None],
            "reward": jnp.asarray(arrays["reward"], jnp.float32)[None],
            "terminal": jnp.asarray(arrays["terminal"])[None],
            OBJECT_FIELD: jnp.asarray(arrays[OBJECT_FIELD], jnp.float32)[None],
            "task_id": jnp.asarray(arrays["task_id"], jnp.int32)[None],
            "source": jnp.asarray(arrays["source"], jnp.int32)[None]}
    return replay.BufferState(data=data, valid=jnp.asarray(arrays["valid"])[None],
                              ptr=jnp.zeros((1,), jnp.int32),
                              added=jnp.asarray(int(arrays["valid"].sum()), jnp.int32))


def _draw(sources: list[dict], num_transitions: int | None, rng) -> dict:
    """`num_transitions` (None = all) drawn uniformly from `sources` -> flat arrays (the
    drawn slots and their next frames, chronological per source) with `valid`."""
    # valid slots by chronological position; the last position is always frame-only
    pools = [np.flatnonzero(s["valid"][chronological(s)][:-1]) for s in sources]
    total = sum(len(p) for p in pools)
    n = total if num_transitions is None else int(num_transitions)
    if not 1 <= n <= total:
        raise ValueError(f"init_transitions={num_transitions}; allowed: 1..{total} "
                         f"(transitions in the prior runs' buffers)")
    chosen = np.sort(rng.choice(total, n, replace=False))
    offsets = np.cumsum([0] + [len(p) for p in pools])
    pieces = {"valid": []}
    for s, pool, lo, hi in zip(sources, pools, offsets[:-1], offsets[1:]):
        pick = chosen[(chosen >= lo) & (chosen < hi)] - lo
        if pick.size == 0:
            continue
        order = chronological(s)
        drawn = pool[pick]  # positions in chronological order
        keep = np.union1d(drawn, drawn + 1)  # successor of a valid slot is always in range
        slots = order[keep]
        for k in s:
            if k in ("valid", "ptr", "format_version", "task"):
                continue
            pieces.setdefault(k, []).append(s[k][slots])
        pieces["valid"].append(np.isin(keep, drawn))
    return {k: np.concatenate(v) for k, v in pieces.items()}
