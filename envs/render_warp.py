"""Optional fast path: MuJoCo Warp's batch renderer behind the pure-JAX camera outputs.

MJX ships a Warp renderer (`mujoco.mjx.render`: BVH ray casting in Warp kernels, every
camera of every world in one launch) when the optional `warp-lang` package is installed.
It needs Warp-implementation model and data, while our physics runs MJX's JAX
implementation; rendering reads only poses, so each call copies the JAX data's geom and
camera poses into a Warp data template, refits the BVH and renders. The template's lights
come from one forward pass at build time, which is exact for world-fixed lights (what the
scene has; other light modes are refused).

A Warp render context is sized for a number of worlds: the function this module builds
must be vmapped over exactly `nworld` envs (MuJoCo Playground's Madrona path has the same
rule). Depth (z-depth, metres, 0 for no hit) and geom ids (-1 for no hit) agree with
`envs.render.render_camera` (tests, run where warp is installed); colours do not: Warp
shades with specular highlights and a black background. Train and deploy with one renderer.
"""

from __future__ import annotations

import importlib.util
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

INSTALL = "pip install warp-lang; MuJoCo Warp itself ships inside mujoco"


def available() -> bool:
    """True when MJX can use Warp (the `warp-lang` package is importable)."""
    if importlib.util.find_spec("warp") is None:
        return False
    import mujoco.mjx.warp as mjxw
    return bool(mjxw.WARP_INSTALLED)


def make_warp_cameras(mj_model: mujoco.MjModel, nworld: int, height: int, width: int,
                      cameras=("overhead", "palm")) -> Callable:
    """-> render(d) -> {camera: (rgb uint8[H, W, 3], depth float32[H, W], geom_id
    int32[H, W])} for one JAX-implementation `mjx.Data`, to be vmapped over `nworld` envs.
    Geom groups 0-2 are seen, as on the pure-JAX path."""
    if not available():
        raise ValueError(f"renderer='warp' needs NVIDIA Warp ({INSTALL}); allowed without "
                         "it: 'jax'")
    if not (isinstance(nworld, int) and nworld >= 1):
        raise ValueError(f"render_batch={nworld!r}: allowed an int >= 1 (the vmapped envs)")
    if np.any(mj_model.light_mode != mujoco.mjtCamLight.mjCAMLIGHT_FIXED) or np.any(
            mj_model.light_bodyid != 0):
        raise ValueError("renderer='warp': allowed only world-fixed lights (light_mode fixed, "
                         "body 0)")
    from mujoco import mjx
    from mujoco.mjx._src import bvh
    from mujoco.mjx.warp import render_context

    ids = []
    for cam in cameras:
        cid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
        if cid < 0:
            names = [mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, i)
                     for i in range(mj_model.ncam)]
            raise ValueError(f"camera={cam!r}; allowed: {', '.join(names)}")
        ids.append(cid)

    model = mjx.put_model(mj_model, impl="warp")
    template = jax.jit(mjx.forward)(model, mjx.make_data(mj_model, impl="warp"))
    rc = mjx.create_render_context(
        mjm=mj_model, nworld=nworld, cam_res=(width, height), use_textures=False,
        use_shadows=False, render_rgb=True, render_depth=True, render_seg=True,
        enabled_geom_groups=[0, 1, 2])
    ctx = rc.pytree()
    warp_rc = render_context.get(ctx)
    adr = {k: np.asarray(getattr(warp_rc, f"{k}_adr").numpy()) for k in ("rgb", "depth", "seg")}
    n = height * width

    def draw(qpos, geom_xpos, geom_xmat, cam_xpos, cam_xmat):
        dw = template.replace(qpos=qpos, geom_xpos=geom_xpos, geom_xmat=geom_xmat,
                              cam_xpos=cam_xpos, cam_xmat=cam_xmat)
        dw = bvh.refit_bvh(model, dw, ctx)
        return mjx.render_with_segmentation(model, dw, ctx)[:3]

    @jax.custom_batching.custom_vmap
    def draw_checked(*poses):  # unbatched: a context of one world (render_batch=1)
        return draw(*poses)

    @draw_checked.def_vmap
    def _(axis_size, in_batched, *poses):
        if axis_size != nworld:
            raise ValueError(f"renderer='warp': vmapped over {axis_size} envs; allowed: "
                             f"render_batch={nworld} (one vmap level)")
        poses = [p if b else jnp.broadcast_to(p, (axis_size,) + p.shape)
                 for p, b in zip(poses, in_batched)]
        return jax.vmap(draw)(*poses), (True, True, True)

    def render(d) -> dict:
        rgb, depth, seg = draw_checked(d.qpos, d.geom_xpos, d.geom_xmat, d.cam_xpos,
                                       d.cam_xmat)
        out = {}
        for cam, cid in zip(cameras, ids):
            a, b, s = (int(adr[k][cid]) for k in ("rgb", "depth", "seg"))
            packed = rgb[..., a:a + n].reshape(rgb.shape[:-1] + (height, width))
            colour = jnp.stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF],
                               -1).astype(jnp.uint8)
            dep = depth[..., b:b + n].reshape(depth.shape[:-1] + (height, width))
            gid = seg[..., s:s + n, 0].reshape(seg.shape[:-2] + (height, width))
            out[cam] = (colour, dep.astype(jnp.float32), gid.astype(jnp.int32))
        return out

    render.context = rc  # the context's buffers live as long as this object holds them
    return render
