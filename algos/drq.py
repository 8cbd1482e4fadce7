"""DrQ random-shift augmentation for uint8 camera images.

Why: with image observations RLPD overfits the critic unless the inputs are augmented (DrQ,
Kostrikov et al.). Each image is edge-padded by 4 pixels and a random HxW crop is taken, with
an independent shift per sample and per camera (and, in the update, independently for `obs`
and `next_obs`). The critic loss trains the shared encoder; the actor sees its features
through `jax.lax.stop_gradient` (see `rlpd.py`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

PAD = 4


def random_shift(key: jax.Array, images: jax.Array, pad: int = PAD) -> jax.Array:
    """`[B, H, W, C]` uint8 -> same shape, each sample shifted by its own (dy, dx) in
    [-pad, pad] with edge padding."""
    assert images.ndim == 4 and images.dtype == jnp.uint8, (images.shape, images.dtype)
    b, h, w, c = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (b, 2), 0, 2 * pad + 1)

    def crop(img, off):
        return jax.lax.dynamic_slice(img, (off[0], off[1], 0), (h, w, c))

    return jax.vmap(crop)(padded, offsets)


def augment_obs(key: jax.Array, obs: dict, cameras: tuple[str, ...], pad: int = PAD) -> dict:
    """Shift every camera of a batched observation dict with its own key."""
    if not cameras:
        return obs
    keys = jax.random.split(key, len(cameras))
    out = dict(obs)
    for k, cam in zip(keys, cameras):
        x = obs[cam]
        lead = x.shape[:-3]
        flat = x.reshape((-1,) + x.shape[-3:])
        out[cam] = random_shift(k, flat, pad).reshape(lead + x.shape[-3:])
    return out


def augment_batch(key: jax.Array, batch: dict, cameras: tuple[str, ...],
                  pad: int = PAD) -> dict:
    """Independent shifts for `obs` and `next_obs` of a minibatch."""
    if not cameras:
        return batch
    k1, k2 = jax.random.split(key)
    return {**batch, "obs": augment_obs(k1, batch["obs"], cameras, pad),
            "next_obs": augment_obs(k2, batch["next_obs"], cameras, pad)}
