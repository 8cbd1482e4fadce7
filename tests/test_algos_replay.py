"""Replay: ring wraparound, next-observation by index across episode boundaries, the
prior/online split and its empty-prior fallback, save/load."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from algos import replay

E, CAP = 2, 16  # two env rows of 8 slots


def example():
    return {"obs": {"state": jnp.zeros((2,), jnp.float32), "cam": jnp.zeros((4, 4, 3), jnp.uint8)},
            "action": jnp.zeros((1,)), "reward": jnp.zeros(()), "terminal": jnp.zeros((), bool)}


def frame(t):
    """A distinct observation per (row, time): state = [row, t], cam filled with t."""
    t = jnp.asarray(t, jnp.int32)
    return {"state": jnp.stack([jnp.arange(E, dtype=jnp.float32),
                                jnp.broadcast_to(t, (E,)).astype(jnp.float32)], -1),
            "cam": jnp.broadcast_to((t % 256).astype(jnp.uint8), (E, 4, 4, 3))}


def rollout(buf, n_steps, ep_len):
    """Steps with episodes of `ep_len`; the final next-obs is a special frame 1000+t."""
    state = buf.init()
    add = jax.jit(buf.add)
    t_obs = 0  # time index of the current obs frame
    for t in range(n_steps):
        last = (t + 1) % ep_len == 0
        nxt = 1000 + t if last else t + 1
        tr = {"obs": frame(t_obs), "next_obs": frame(nxt), "action": jnp.full((E, 1), float(t)),
              "reward": jnp.full((E,), float(t)), "terminal": jnp.full((E,), last),
              "last": jnp.full((E,), last)}
        state = add(state, tr)
        t_obs = t + 1
    return state


@pytest.fixture(scope="module")
def buf():
    return replay.make_buffer(CAP, example(), num_envs=E)


def test_wraparound_keeps_newest(buf):
    state = rollout(buf, 20, ep_len=100)  # no boundary: 8 slots per row, 20 steps
    ptr = np.asarray(state.ptr)
    assert (ptr == 20 % 8).all()
    r = np.asarray(state.data["reward"][0])
    valid = np.asarray(state.valid[0])
    # slot for step t is t % 8; the newest 7 steps are valid, the slot after the newest is the
    # tentative next frame (not sampleable)
    assert sorted(r[valid].tolist()) == list(range(13, 20))
    assert not valid[20 % 8]
    assert int(buf.size(state)) == 2 * 7


def test_next_obs_by_index_across_episode_boundaries(buf):
    ep_len = 3
    state = rollout(buf, 11, ep_len=ep_len)
    batch = jax.jit(buf.sample, static_argnums=2)(state, jax.random.key(0), 256)
    t = np.asarray(batch["reward"]).astype(int)
    nxt = np.asarray(batch["next_obs"]["state"][:, 1]).astype(int)
    obs_t = np.asarray(batch["obs"]["state"][:, 1]).astype(int)
    last = (t + 1) % ep_len == 0
    expect_next = np.where(last, 1000 + t, t + 1)
    np.testing.assert_array_equal(nxt, expect_next)
    np.testing.assert_array_equal(np.asarray(batch["next_obs"]["cam"][:, 0, 0, 0]),
                                  expect_next % 256)
    # obs of step t is frame t (the reset frame after a boundary is t as well here)
    np.testing.assert_array_equal(obs_t, t)
    np.testing.assert_array_equal(np.asarray(batch["discount_mask"]), 1.0 - last)
    assert last.any() and (~last).any()
    # both rows sampled and rows keep their own data
    rows = np.asarray(batch["obs"]["state"][:, 0])
    assert set(rows.tolist()) == {0.0, 1.0}


def test_mixed_split_exact_and_fallback(buf):
    prior = replay.make_prior_buffer(CAP, example(), num_envs=E)
    online_state = rollout(buf, 5, ep_len=100)
    prior_state = replay.to_prior(rollout(buf, 6, ep_len=100), task_id=7)
    for bsz, frac in [(8, 0.5), (9, 0.5), (10, 0.3)]:
        sample = replay.make_mixed_sampler(buf, prior, bsz, frac, num_batches=3)
        n_prior = int(np.floor(bsz * frac))
        assert sample.n_prior == n_prior
        b = jax.jit(sample)(online_state, prior_state, jax.random.key(1))
        assert b["reward"].shape == (3, bsz)
        is_prior = np.asarray(b["is_prior"])
        assert (is_prior.sum(1) == n_prior).all()
        assert (np.asarray(b["task_id"])[is_prior] == 7).all()
        assert (np.asarray(b["task_id"])[~is_prior] == -1).all()
        # empty prior: everything from online (online rewards are < 5)
        b = jax.jit(sample)(online_state, prior.init(), jax.random.key(1))
        assert not np.asarray(b["is_prior"]).any()
        assert (np.asarray(b["reward"]) < 5).all() and b["reward"].shape == (3, bsz)


def test_save_load_roundtrip(buf, tmp_path):
    state = rollout(buf, 9, ep_len=4)
    path = tmp_path / "buf.npz"
    replay.save(str(path), state)
    back = replay.load(str(path), buf.init())
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(back)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with np.load(path) as f:
        bad = dict(f)
    bad["__schema_version__"] = np.asarray(99)
    np.savez_compressed(tmp_path / "bad.npz", **bad)
    with pytest.raises(ValueError, match="schema version"):
        replay.load(str(tmp_path / "bad.npz"), buf.init())


def test_masked_row_is_left_untouched(buf):
    """`add(mask=...)`: a row whose episode has ended is not written (slots, valid flags,
    pointer, count), while the other row adds as usual: the same as adding to it alone."""
    state = rollout(buf, 5, ep_len=3)
    tr = {"obs": frame(50), "next_obs": frame(51), "action": jnp.full((E, 1), 50.0),
          "reward": jnp.full((E,), 50.0), "terminal": jnp.zeros((E,), bool),
          "last": jnp.zeros((E,), bool)}
    masked = jax.jit(buf.add)(state, tr, jnp.asarray([False, True]))
    full = jax.jit(buf.add)(state, tr)
    for a, m, f in zip(jax.tree.leaves(state), jax.tree.leaves(masked), jax.tree.leaves(full)):
        if np.ndim(a) == 0:  # `added`
            continue
        np.testing.assert_array_equal(np.asarray(m)[0], np.asarray(a)[0])  # row 0 as before
        np.testing.assert_array_equal(np.asarray(m)[1], np.asarray(f)[1])  # row 1 as added
    assert int(masked.added) == int(state.added) + 1 and int(full.added) == int(state.added) + 2


def test_bad_capacity():
    with pytest.raises(ValueError, match="capacity"):
        replay.make_buffer(10, example(), num_envs=3)


def test_draws_match_jax_choice_and_never_pick_an_invalid_slot():
    """`_draw` is jax.random.choice's sampler with the binary search unrolled: the same
    indices for the same key, and zero-probability slots are never drawn."""
    p = jax.random.uniform(jax.random.PRNGKey(0), (1000,))
    p = jnp.where(jnp.arange(1000) % 7 == 3, 0.0, p)  # every 7th slot invalid
    p = p / jnp.sum(p)
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        got = np.asarray(replay._draw(key, p, 4096))
        want = np.asarray(jax.random.choice(key, 1000, (4096,), p=p))
        np.testing.assert_array_equal(got, want)
        assert not np.any(got % 7 == 3) and got.min() >= 0 and got.max() < 1000
    # no loop beyond the random bits' own (threefry is a loop on the CPU only)
    loops = [jax.jit(f).lower(key).as_text().count("stablehlo.while") for f in
             (lambda k: replay._draw(k, p, 8), lambda k: jax.random.uniform(k, (8,)),
              lambda k: jax.random.choice(k, 1000, (8,), p=p))]
    assert loops[0] == loops[1] < loops[2], loops
