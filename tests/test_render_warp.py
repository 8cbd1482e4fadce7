"""The optional Warp renderer (renderer='warp'): the same depth and geom ids as C MuJoCo's
mj_ray, the same env observations apart from colour. These run where `warp-lang` is
installed (MJX runs Warp on the CPU too); CI has no Warp and checks only the refusals."""

import jax
import mujoco
import numpy as np
import pytest

import envs
from envs import render_warp
from harness import config as config_lib
from tests.test_render import SIZE, _mj_ray_image

B = 3
needs_warp = pytest.mark.skipif(not render_warp.available(), reason="warp-lang not installed")


@pytest.fixture(scope="module")
def pair():
    """One task's env with each renderer, and a randomised batch from both."""
    kw = {"pixels": True, "image_size": SIZE}
    ew = envs.make("valve_pose_b", renderer="warp", render_batch=B, **kw)
    ej = envs.make("valve_pose_b", **kw)
    keys = jax.random.split(jax.random.PRNGKey(4), B)
    actions = jax.random.uniform(jax.random.PRNGKey(5), (B, ew.action_size), minval=-1,
                                 maxval=1)
    out = []
    for env in (ew, ej):
        state = jax.jit(jax.vmap(env.step))(jax.jit(jax.vmap(env.reset))(keys), actions)
        out.append(state)
    return ew, out[0], out[1]


@needs_warp
def test_warp_depth_and_ids_match_mj_ray(pair):
    env, state, _ = pair
    fn = render_warp.make_warp_cameras(env.mj_model, B, SIZE, SIZE)
    images = jax.jit(jax.vmap(fn))(state.pipeline_state)
    m, data = env.mj_model, mujoco.MjData(env.mj_model)
    pipe = jax.tree.map(np.asarray, state.pipeline_state)
    for camera in ("overhead", "palm"):
        _, depth, gid = map(np.asarray, images[camera])
        for b in range(B):
            data.qpos[:] = pipe.qpos[b]
            data.geom_xpos[:] = pipe.geom_xpos[b]
            data.geom_xmat[:] = pipe.geom_xmat[b].reshape(-1, 9)
            data.cam_xpos[:] = pipe.cam_xpos[b]
            data.cam_xmat[:] = pipe.cam_xmat[b].reshape(-1, 9)
            ref_depth, ref_gid = _mj_ray_image(m, data, camera)
            assert (gid[b] == ref_gid).mean() >= 0.999, (camera, b)
            both = (gid[b] >= 0) & (ref_gid >= 0)
            assert np.abs(depth[b][both] - ref_depth[both]).max() < 1e-4, (camera, b)
            assert (depth[b][gid[b] < 0] == 0).all()


@needs_warp
def test_warp_env_obs_match_the_jax_env(pair):
    _, sw, sj = pair
    # the same physics (the programs differ, so float32 rounding may too)
    np.testing.assert_allclose(sw.obs["state"], sj.obs["state"], atol=1e-5)
    for cam in ("overhead", "palm"):
        assert sw.obs[cam].shape == (B, SIZE, SIZE, 3) and sw.obs[cam].dtype == np.uint8
        assert len(np.unique(np.asarray(sw.obs[cam]).reshape(-1, 3), axis=0)) > 8


@needs_warp
def test_warp_refuses_another_batch_size(pair):
    env = pair[0]
    with pytest.raises(ValueError, match="vmapped over 2 envs; allowed: render_batch=3"):
        jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 2))


def test_warp_config_is_checked_before_anything_runs():
    with pytest.raises(ValueError, match="render_batch=0; allowed: an int >= 1"):
        envs.make("valve_pose_a", pixels=True, renderer="warp")
    with pytest.raises(ValueError, match="renderer='vulkan'; allowed: jax, warp"):
        envs.make("valve_pose_a", renderer="vulkan")
    envs.make_config(renderer="warp")  # no cameras, nothing to size: valid
    with pytest.raises(ValueError, match="env.renderer='warp': allowed 'jax' in training"):
        config_lib.build("smoke", "valve_pose_a", {"env.renderer": "warp"})


@pytest.mark.skipif(render_warp.available(), reason="warp-lang is installed here")
def test_warp_missing_is_a_clear_error():
    with pytest.raises(ValueError, match="needs NVIDIA Warp .*pip install warp-lang"):
        envs.make("valve_pose_a", pixels=True, renderer="warp", render_batch=2)
