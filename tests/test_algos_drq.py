"""DrQ: shifts are per sample and per camera, and are edge-padded translations; the actor
loss sends no gradient into the shared encoder while the critic loss does."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from algos import drq, replay, rlpd

H = 12


def pattern(b):
    """Distinct pixel values so any shift is visible: value = 10*y + x (+ channel)."""
    y, x = np.mgrid[:H, :H]
    img = np.stack([10 * y + x, 10 * y + x + 1, 10 * y + x + 2], -1).astype(np.uint8)
    return jnp.asarray(np.broadcast_to(img, (b, H, H, 3)))


def offsets_of(out, img, pad=4):
    """Recover each sample's crop offset by matching against the numpy edge-padded image."""
    padded = np.pad(np.asarray(img[0]), ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    found = []
    for o in np.asarray(out):
        hits = [(dy, dx) for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)
                if (padded[dy:dy + H, dx:dx + H] == o).all()]
        assert hits, "output is not an edge-padded shift of the input"
        found.append(hits[0])
    return found


def test_shift_per_sample_and_per_camera():
    img = pattern(16)
    obs = {"overhead": img, "palm": img, "state": jnp.zeros((16, 3))}
    out = jax.jit(drq.augment_obs, static_argnums=2)(jax.random.key(0), obs,
                                                     ("overhead", "palm"))
    assert out["overhead"].shape == img.shape and out["overhead"].dtype == jnp.uint8
    off_a = offsets_of(out["overhead"], img)
    off_b = offsets_of(out["palm"], img)
    assert len(set(off_a)) > 4  # different samples, different shifts
    assert off_a != off_b  # cameras shifted independently
    np.testing.assert_array_equal(out["state"], obs["state"])


IMG_SPEC = {"state": jax.ShapeDtypeStruct((3,), jnp.float32),
            "cam": jax.ShapeDtypeStruct((H, H, 3), jnp.uint8)}
IMG_CFG = rlpd.RLPDConfig(hidden=(8,), num_critics=2, batch_size=4, utd=1,
                          encoder_kwargs=(("features", (4,)), ("strides", (2,)),
                                          ("num_spatial", 2), ("latent", 8)))


@pytest.fixture(scope="module")
def agent():
    return rlpd.make_rlpd(IMG_CFG, IMG_SPEC, 2)


def test_actor_loss_sends_no_gradient_to_encoder(agent):
    s = jax.jit(agent.init)(jax.random.key(0))
    k = jax.random.split(jax.random.key(1), 3)
    obs = {"state": jax.random.normal(k[0], (4, 3)),
           "cam": jax.random.randint(k[1], (4, H, H, 3), 0, 255).astype(jnp.uint8)}
    eps = jax.random.normal(k[2], (4, 2))
    batch = {"obs": obs, "next_obs": obs, "action": jnp.zeros((4, 2)),
             "reward": jnp.ones((4,)), "discount_mask": jnp.ones((4,))}

    @jax.jit
    def grads(s):
        ga = jax.grad(lambda cp: agent.losses.actor(s.actor_params, cp, s.log_alpha, obs,
                                                    eps)[0])(s.critic_params)
        gc = jax.grad(lambda cp: agent.losses.critic(cp, s.target_critic_params,
                                                     s.actor_params, s.log_alpha, batch, eps,
                                                     jnp.array([0, 1]))[0])(s.critic_params)
        return ga, gc

    ga, gc = grads(s)
    enc_a = jax.tree.leaves(ga["obs_encoder"])
    assert enc_a and all((np.asarray(g) == 0).all() for g in enc_a)
    assert any(np.abs(np.asarray(g)).sum() > 0 for g in jax.tree.leaves(gc["obs_encoder"]))
    # the actor loss does reach the critic heads (it is their Q the actor climbs)
    assert any(np.abs(np.asarray(g)).sum() > 0 for g in jax.tree.leaves(ga["ensemble"]))


def test_pixel_update_end_to_end(agent):
    """Image replay (frames stored once) -> 50/50 sampler -> DrQ update -> act."""
    ex = {"obs": {"state": jnp.zeros((3,)), "cam": jnp.zeros((H, H, 3), jnp.uint8)},
          "action": jnp.zeros((2,)), "reward": jnp.zeros(()), "terminal": jnp.zeros((), bool)}
    online, prior = replay.make_buffer(8, ex), replay.make_prior_buffer(8, ex)
    sample = replay.make_mixed_sampler(online, prior, IMG_CFG.batch_size, 0.5, IMG_CFG.utd)
    cam = pattern(1)
    tr = {"obs": {"state": jnp.ones((1, 3)), "cam": cam}, "action": jnp.zeros((1, 2)),
          "next_obs": {"state": jnp.ones((1, 3)), "cam": cam}, "reward": jnp.ones((1,)),
          "terminal": jnp.zeros((1,), bool), "last": jnp.ones((1,), bool)}

    @jax.jit
    def step(s, key):
        buf = online.add(online.init(), tr)
        prior_st = replay.to_prior(online.add(online.init(), tr), task_id=3)
        batch = sample(buf, prior_st, key)
        s, m = agent.update(s, batch, key)
        return s, m, agent.act(s, tr["obs"], key)

    s, m, a = step(jax.jit(agent.init)(jax.random.key(0)), jax.random.key(1))
    assert all(np.isfinite(float(v)) for v in m.values())
    assert a.shape == (1, 2) and (np.abs(np.asarray(a)) <= 1).all()
