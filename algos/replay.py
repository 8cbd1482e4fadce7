"""Device-resident replay: fixed-capacity ring buffers as pure functions over a frozen pytree.

Why this shape: the REBOOT loop (Algorithm 1) runs env steps and UTD updates inside one jitted
scan, so replay must live on the device and never branch in Python on traced values
(flashbax-style: a factory binds the static layout and returns `init`, `add`, `sample`).

Layout. Storage is `[num_envs, capacity_per_env, ...]`: one ring per env row, so a vmapped
batch of envs adds one step for every row in a single scatter. Each slot holds one step:
`obs`, `action`, `reward`, `terminal` and a `valid` flag.

Images stored once (next observation by index). A transition's next observation is the `obs`
of slot `i + 1` (mod capacity) of the same row. `add` writes the step at the row's pointer
`p` *and* writes `next_obs` tentatively into slot `p + 1` with `valid=False` ("frame-only"):
  * not `last`: the pointer advances by 1; the next `add` overwrites slot `p + 1` with its
    `obs` (which equals this `next_obs`: the caller's contract) and marks it valid;
  * `last` (episode end, terminal or truncated): the pointer advances by 2, so the true final
    frame stays in slot `p + 1` as a frame-only slot and the reset observation of the next
    episode goes to `p + 2`.
So every valid slot always has its correct next frame at `i + 1`, the newest transition is
sampleable at once, and an episode boundary costs one slot (1/episode_length of capacity).
Only valid slots are sampled (uniformly, via their mask).

Prior buffers (earlier tasks) are the same ring with three more per-step fields: `task_id`
(int32), `source` (int32: which prior data the row belongs to, when lanes of one program
draw from different prior data, `of_source`) and the stored reward, which is the *static*
reward the earlier run assigned. The mixed sampler draws `floor(batch_size *
prior_fraction)` rows from the prior buffer (default 0.5: exactly half for even batches;
for odd batches the online half gets the extra row) and the rest from the online buffer;
while the prior buffer is empty those rows come from the online buffer instead (a
`jnp.where`, no Python branch on traced values).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

SCHEMA_VERSION = 1
STEP_FIELDS = ("action", "reward", "terminal")  # besides the observation pytree


@flax.struct.dataclass
class BufferState:
    """All replay state. `data` leaves are `[num_envs, capacity, ...]`."""

    data: dict  # {"obs": pytree, "action", "reward", "terminal"[, "task_id"]}
    valid: jax.Array  # [E, C] bool: slot holds a sampleable transition
    ptr: jax.Array  # [E] int32: next slot to write per row
    added: jax.Array  # int32 scalar: transitions added so far (monotone, for metrics)


class Buffer(NamedTuple):
    init: Callable[[], BufferState]
    add: Callable[..., BufferState]
    sample: Callable[[BufferState, jax.Array, int], dict]
    size: Callable[[BufferState], jax.Array]
    capacity: int
    num_envs: int


def _check_example(example: dict) -> None:
    for k in ("obs", "action", "reward", "terminal"):
        if k not in example:
            raise ValueError(f"example_transition needs key {k!r}; got {sorted(example)}")


def make_buffer(capacity: int, example_transition: dict, num_envs: int = 1,
                extra_fields: tuple[str, ...] = ()) -> Buffer:
    """-> Buffer(init, add, sample, size) for transitions shaped like `example_transition`.

    `example_transition` is one unbatched step: {"obs": pytree, "action": [A],
    "reward": [], "terminal": []} plus any `extra_fields` (stored per step). `capacity` is the
    total slot count, split evenly over `num_envs` rows (so it must divide).
    """
    if capacity < 4 or capacity % num_envs or capacity // num_envs < 4:
        raise ValueError(f"capacity must be >= 4 per env row and divisible by num_envs; "
                         f"got capacity={capacity}, num_envs={num_envs}")
    _check_example(example_transition)
    E, C = num_envs, capacity // num_envs
    keys = ("obs",) + STEP_FIELDS + tuple(extra_fields)
    example = {k: jax.tree.map(jnp.asarray, example_transition[k]) for k in keys}

    def init() -> BufferState:
        data = jax.tree.map(lambda x: jnp.zeros((E, C) + x.shape, x.dtype), example)
        return BufferState(data=data, valid=jnp.zeros((E, C), bool),
                           ptr=jnp.zeros((E,), jnp.int32), added=jnp.zeros((), jnp.int32))

    def add(state: BufferState, transition: dict, mask=None) -> BufferState:
        """Add one step per env row. `transition` leaves are `[E, ...]` and hold `obs`,
        `action`, `reward`, `terminal`, `last` (episode ended: terminal or truncated),
        `next_obs` (the true next frame, the final one at `last`) and `extra_fields`.
        Contract: unless `last`, `next_obs` equals the next call's `obs` for that row.
        `mask` ([E] bool, None = all): rows left False are not written at all (their
        slots, pointer and count stay), by out-of-range scatter indices that XLA drops, so
        a row whose episode has ended costs no select over its ring."""
        rows = jnp.arange(E)
        last = jnp.asarray(transition["last"], bool)
        assert last.shape == (E,), f"last must be [{E}], got {last.shape}"
        write = jnp.ones((E,), bool) if mask is None else jnp.asarray(mask, bool)
        assert write.shape == (E,), f"mask must be [{E}], got {write.shape}"
        # a masked row aims at slots C and C + 1: out of range, distinct, dropped
        p = jnp.where(write, state.ptr, C)
        q = jnp.where(write, (state.ptr + 1) % C, C + 1)

        def put(buf, x, idx):
            assert x.shape == buf.shape[:1] + buf.shape[2:], (x.shape, buf.shape)
            return buf.at[rows, idx].set(x.astype(buf.dtype), mode="drop")

        # obs at p and the next frame at q (frame-only, overwritten by the next add unless
        # `last`) as one scatter of two distinct slots per row. Two sequential single-row
        # updates become dynamic-update-slices, which XLA copied whole inside a scan that
        # adds, then samples UTD 4 batches (the memory benchmark's loop at one seed: 4.99 GB
        # of scratch for a 200K buffer, 0.65 GB with one scatter; CPU compile)
        rows2 = jnp.stack([rows, rows], axis=1)
        slots = jnp.stack([p, q], axis=1)

        def put_pair(buf, x, nx):
            pair = jnp.stack([x, nx], axis=1).astype(buf.dtype)  # [E, 2, ...]
            assert pair.shape == buf.shape[:1] + (2,) + buf.shape[2:], (pair.shape, buf.shape)
            return buf.at[rows2, slots].set(pair, unique_indices=True, mode="drop")

        data = dict(state.data)
        data["obs"] = jax.tree.map(put_pair, data["obs"], transition["obs"],
                                   transition["next_obs"])
        for k in keys[1:]:
            data[k] = put(data[k], jnp.asarray(transition[k]), p)
        valid = state.valid.at[rows, p].set(True, mode="drop").at[rows, q].set(
            False, mode="drop")
        ptr = ((state.ptr + 1 + last.astype(jnp.int32)) % C).astype(jnp.int32)
        ptr = jnp.where(write, ptr, state.ptr)
        added = state.added + jnp.sum(write).astype(jnp.int32)
        return BufferState(data=data, valid=valid, ptr=ptr, added=added)

    def size(state: BufferState) -> jax.Array:
        return jnp.sum(state.valid).astype(jnp.int32)

    def sample(state: BufferState, key: jax.Array, batch_size: int) -> dict:
        """Uniform over valid slots -> {"obs", "next_obs", "action", "reward", "terminal",
        "discount_mask", extras...}, each `[batch_size, ...]`. An empty buffer returns
        arbitrary (zero) rows; callers mask with `size`."""
        with jax.named_scope("replay_sample"):  # a label for profiles, nothing more
            return _sample(state, key, batch_size)

    def _sample(state: BufferState, key: jax.Array, batch_size: int) -> dict:
        v = state.valid.reshape(-1).astype(jnp.float32)
        empty = jnp.sum(v) == 0
        p = jnp.where(empty, jnp.ones_like(v), v)
        flat = _draw(key, p / jnp.sum(p), batch_size)
        e, i = flat // C, flat % C
        j = (i + 1) % C
        out = {k: state.data[k][e, i] for k in keys[1:]}
        out["obs"] = jax.tree.map(lambda b: b[e, i], state.data["obs"])
        out["next_obs"] = jax.tree.map(lambda b: b[e, j], state.data["obs"])
        out["discount_mask"] = 1.0 - out["terminal"].astype(jnp.float32)
        return out

    return Buffer(init=init, add=add, sample=sample, size=size, capacity=capacity, num_envs=E)


def _draw(key: jax.Array, p: jax.Array, n: int) -> jax.Array:
    """`n` indices drawn with replacement with probabilities `p`: the same draws as
    `jax.random.choice(key, p.size, (n,), p=p)`, but its binary search is unrolled
    (`searchsorted(method="scan_unrolled")`): the default is a while loop, which on a GPU
    pays a kernel and a device-to-host check per halving (18 for a 200K ring), twice per
    minibatch draw."""
    cdf = jnp.cumsum(p)
    r = cdf[-1] * (1 - jax.random.uniform(key, (n,), dtype=cdf.dtype))
    return jnp.searchsorted(cdf, r, method="scan_unrolled").astype(jnp.int32)


def make_prior_buffer(capacity: int, example_transition: dict, num_envs: int = 1,
                      extra_fields: tuple[str, ...] = ()) -> Buffer:
    """A ring for earlier tasks' data: adds `task_id` and `source` (int32) per step;
    `reward` is static."""
    ex = dict(example_transition)
    for k in PRIOR_FIELDS:
        ex.setdefault(k, jnp.zeros((), jnp.int32))
    return make_buffer(capacity, ex, num_envs=num_envs,
                       extra_fields=tuple(extra_fields) + PRIOR_FIELDS)


PRIOR_FIELDS = ("task_id", "source")  # a prior ring's per-step ints (online rows: -1)


def to_prior(state: BufferState, task_id: int, source: int = 0) -> BufferState:
    """An online buffer's state -> a prior buffer's state (its rewards become static)."""
    tid = jnp.full(state.valid.shape, task_id, jnp.int32)
    return state.replace(data={**state.data, "task_id": tid,
                               "source": jnp.full(state.valid.shape, source, jnp.int32)})


def of_source(state: BufferState, source) -> BufferState:
    """The prior ring as one lane sees it: only rows of prior data `source` (an int32,
    traced or not) stay valid; a negative source sees an empty ring."""
    return state.replace(valid=state.valid & (state.data["source"] == source))


def make_mixed_sampler(online: Buffer, prior: Buffer, batch_size: int,
                       prior_fraction: float = 0.5, num_batches: int = 1,
                       online_task_id: int = -1) -> Callable:
    """-> sample(online_state, prior_state, key) -> batch with leaves `[num_batches, B, ...]`.

    Rows `[:n_prior]` of each minibatch come from the prior buffer, with
    `n_prior = floor(batch_size * prior_fraction)`, the rest from the online buffer. While the
    prior buffer is empty, the prior rows are online rows instead. Adds `task_id` (online rows:
    `online_task_id`) and `is_prior` (bool) per row.
    """
    if not 0.0 <= prior_fraction <= 1.0:
        raise ValueError(f"prior_fraction must be in [0, 1]; got {prior_fraction}")
    if batch_size < 1 or num_batches < 1:
        raise ValueError(f"batch_size and num_batches must be >= 1; got {batch_size}, "
                         f"{num_batches}")
    n_prior = int(np.floor(batch_size * prior_fraction))
    total = batch_size * num_batches

    def sample(online_state: BufferState, prior_state: BufferState, key: jax.Array) -> dict:
        k_on, k_pr = jax.random.split(key)
        on = online.sample(online_state, k_on, total)
        on["task_id"] = jnp.full((total,), online_task_id, jnp.int32)
        on["source"] = jnp.full((total,), -1, jnp.int32)
        on["is_prior"] = jnp.zeros((total,), bool)
        on = jax.tree.map(lambda x: x.reshape((num_batches, batch_size) + x.shape[1:]), on)
        if n_prior == 0:
            return on
        pr = prior.sample(prior_state, k_pr, n_prior * num_batches)
        pr["is_prior"] = jnp.ones((n_prior * num_batches,), bool)
        pr = jax.tree.map(lambda x: x.reshape((num_batches, n_prior) + x.shape[1:]), pr)
        has_prior = prior.size(prior_state) > 0

        def mix(o, p):
            head = jnp.where(has_prior, p.astype(o.dtype), o[:, :n_prior])
            return jnp.concatenate([head, o[:, n_prior:]], axis=1)

        return jax.tree.map(mix, on, pr)

    sample.n_prior = n_prior
    return sample


# ----------------------------------------------------------------------------- disk

def save(path: str, state: BufferState) -> None:
    """Compressed .npz with a schema version; leaves keyed by their pytree path."""
    leaves = jax.tree_util.tree_leaves_with_path(state)
    arrays = {jax.tree_util.keystr(k): np.asarray(v) for k, v in leaves}
    arrays["__schema_version__"] = np.asarray(SCHEMA_VERSION)
    np.savez_compressed(path, **arrays)


def load(path: str, like: BufferState) -> BufferState:
    """Load into the structure of `like` (e.g. `buffer.init()`); checks version and shapes."""
    with np.load(path) as f:
        version = int(f["__schema_version__"]) if "__schema_version__" in f else None
        if version != SCHEMA_VERSION:
            raise ValueError(f"{path}: replay schema version {version}, expected "
                             f"{SCHEMA_VERSION}")
        out = []
        for k, v in jax.tree_util.tree_leaves_with_path(like):
            name = jax.tree_util.keystr(k)
            if name not in f:
                raise ValueError(f"{path}: missing field {name}")
            a = f[name]
            if a.shape != v.shape or a.dtype != v.dtype:
                raise ValueError(f"{path}: {name} is {a.dtype}{a.shape}, expected "
                                 f"{v.dtype}{v.shape}")
            out.append(jnp.asarray(a))
    return jax.tree.unflatten(jax.tree.structure(like), out)
