"""The pure-JAX cameras against C MuJoCo's mj_ray on randomised states of every task."""

import functools

import jax
import mujoco
import numpy as np
import pytest

import envs
from envs import render
from tests.conftest import BATCH

SIZE = 32


@functools.lru_cache(maxsize=None)
def _renderer(camera: str, method: str = envs.EnvConfig.render_method):
    fn = lambda m, d: render.render_camera(m, d, camera, SIZE, SIZE, method=method)
    return jax.jit(jax.vmap(fn, (None, 0)))


def _mj_ray_image(m, d, camera):
    """Reference z-depth and geom id per pixel from C MuJoCo (geom groups 0-2)."""
    cid = m.camera(camera).id
    tan_y = np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
    u = ((np.arange(SIZE) + 0.5) / SIZE * 2 - 1) * tan_y
    v = (1 - (np.arange(SIZE) + 0.5) / SIZE * 2) * tan_y
    local = np.stack(np.broadcast_arrays(u[None, :], v[:, None], -np.ones((SIZE, SIZE))), -1)
    norm = np.linalg.norm(local, axis=-1)
    dirs = (local / norm[..., None]) @ d.cam_xmat[cid].reshape(3, 3).T
    groups = np.array([1, 1, 1, 0, 0, 0], np.uint8)
    depth, gid = np.zeros((SIZE, SIZE)), np.zeros((SIZE, SIZE), np.int64)
    out = np.zeros(1, np.int32)
    for i in range(SIZE):
        for j in range(SIZE):
            dist = mujoco.mj_ray(m, d, d.cam_xpos[cid], dirs[i, j], groups, 1, -1, out)
            gid[i, j] = out[0]
            depth[i, j] = dist / norm[i, j] if dist >= 0 else 0.0
    return depth, gid


@pytest.mark.parametrize("task", envs.TASKS)
def test_depth_and_ids_match_mj_ray(task, get_compiled):
    env, reset, step = get_compiled(task)
    state = reset(jax.random.split(jax.random.PRNGKey(11), BATCH))
    key = jax.random.PRNGKey(12)
    for _ in range(3):  # randomise the hand and the object a little
        key, k = jax.random.split(key)
        state = step(state, jax.random.uniform(k, (BATCH, env.action_size), minval=-1,
                                               maxval=1))
    m, data = env.mj_model, mujoco.MjData(env.mj_model)
    qpos = np.asarray(state.pipeline_state.qpos)
    for camera in ("overhead", "palm"):
        _, depth, gid = map(np.asarray, _renderer(camera)(env.mjx_model, state.pipeline_state))
        for b in range(BATCH):
            # C MuJoCo casts against exactly the geom and camera poses the JAX data holds
            data.qpos[:] = qpos[b]
            data.geom_xpos[:] = np.asarray(state.pipeline_state.geom_xpos[b])
            data.geom_xmat[:] = np.asarray(state.pipeline_state.geom_xmat[b]).reshape(-1, 9)
            data.cam_xpos[:] = np.asarray(state.pipeline_state.cam_xpos[b])
            data.cam_xmat[:] = np.asarray(state.pipeline_state.cam_xmat[b]).reshape(-1, 9)
            ref_depth, ref_gid = _mj_ray_image(m, data, camera)
            assert (gid[b] == ref_gid).mean() >= 0.999, (camera, b)
            both = (gid[b] >= 0) & (ref_gid >= 0)
            assert np.abs(depth[b][both] - ref_depth[both]).max() < 1e-4
            assert (depth[b][gid[b] < 0] == 0).all()


def test_overhead_conventions_hand_derived(get_compiled):
    env, reset, _ = get_compiled("pickup_valve")
    state = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    rgb, depth, gid = map(np.asarray, _renderer("overhead")(env.mjx_model, state.pipeline_state))
    table = env.mj_model.geom("table").id
    # the overhead camera is 0.75 m above a horizontal table: z-depth is 0.75 at every pixel
    # that sees the table, whatever the ray's angle (distance along the ray would not be)
    np.testing.assert_allclose(depth[gid == table], 0.75, atol=1e-5)
    assert rgb.dtype == np.uint8 and rgb.shape == (BATCH, SIZE, SIZE, 3)
    # +x (the wall) is image-up: an object at +x shows in the top half
    obj = [env.mj_model.geom(f"valve_c{i}").id for i in range(3)]
    x = np.asarray(state.pipeline_state.xpos[:, env.mj_model.body("object").id, 0])
    for b in range(BATCH):
        rows = np.nonzero(np.isin(gid[b], obj))[0]
        if rows.size and abs(x[b]) > 0.05:
            assert (rows.mean() < SIZE / 2) == (x[b] > 0)


@pytest.mark.parametrize("camera", ["overhead", "palm"])
def test_reduce_method_matches_loop(camera, get_compiled):
    """The per-type reduction finds the same nearest hits as the default geom-loop search
    (which the test above holds to mj_ray): same ids, depth and colours up to rounding."""
    env, reset, step = get_compiled("valve_pose_a")
    state = reset(jax.random.split(jax.random.PRNGKey(3), BATCH))
    state = step(state, jax.random.uniform(jax.random.PRNGKey(4), (BATCH, env.action_size),
                                           minval=-1, maxval=1))
    ref, got = (map(np.asarray, _renderer(camera, m)(env.mjx_model, state.pipeline_state))
                for m in ("loop", "reduce"))
    (rgb0, depth0, gid0), (rgb1, depth1, gid1) = ref, got
    np.testing.assert_array_equal(gid1, gid0)
    np.testing.assert_allclose(depth1, depth0, atol=1e-6)
    assert np.abs(rgb1.astype(int) - rgb0).max() <= 1
    with pytest.raises(ValueError, match="method='scan'; allowed: reduce, loop"):
        render.render_camera(env.mjx_model, state.pipeline_state, camera, 8, 8, method="scan")
    with pytest.raises(ValueError, match="render_method='scan'; allowed: reduce, loop"):
        envs.make("valve_pose_a", pixels=True, render_method="scan")


def test_pixels_obs_and_validation():
    with pytest.raises(ValueError, match="image_size.*32..256"):
        envs.make("tpipe", pixels=True, image_size=16)
    with pytest.raises(ValueError, match="camera='side'.*overhead, palm"):
        env = envs.make("tpipe")
        render.render_camera(env.mjx_model, None, "side", 32, 32)
    assert set(envs.make("tpipe").observation_size) == {"state"}
    env = envs.make("tpipe", pixels=True, image_size=32)
    assert env.observation_size == {"state": (37,), "overhead": (32, 32, 3),
                                    "palm": (32, 32, 3)}


def test_pixel_rollout_reads_every_rendered_frame():
    """The benchmark rollout's summary depends on the images, so XLA cannot drop the
    rendering as dead code (a rollout that only carried them timed physics alone)."""
    from envs.rollout import make_random_rollout
    env = envs.make("valve_pose_a", pixels=True, image_size=32)
    out = make_random_rollout(env, 2, 2)(jax.random.PRNGKey(0))
    assert 10.0 < float(out["mean_pixel"]) < 245.0  # a lit scene, neither black nor white


def _capsule_reference(r, h, p, v):
    """float64: nearest t >= 0 over the side band and both end spheres (every root)."""
    best = np.inf
    a, b, c = v[:2] @ v[:2], v[:2] @ p[:2], p[:2] @ p[:2] - r * r
    if a > 1e-15 and b * b - a * c >= 0:
        for t in ((-b - np.sqrt(b * b - a * c)) / a, (-b + np.sqrt(b * b - a * c)) / a):
            if t >= 0 and abs(p[2] + t * v[2]) <= h:
                best = min(best, t)
    for sign in (1.0, -1.0):
        q = p - np.array([0.0, 0.0, sign * h])
        bb, cc = v @ q, q @ q - r * r
        if bb * bb - cc >= 0:
            for t in (-bb - np.sqrt(bb * bb - cc), -bb + np.sqrt(bb * bb - cc)):
                if t >= 0 and sign * (p[2] + t * v[2]) >= h:
                    best = min(best, t)
    return best


def test_capsule_single_cap_matches_every_root_reference():
    """The renderer tests one end cap per ray (the side where the ray enters the capsule's
    infinite cylinder); rays from outside, aimed at and around capsules of hand-like
    proportions, including steep rays that pass one end and reach the other."""
    rng = np.random.default_rng(0)
    n = 4000
    r = rng.uniform(0.005, 0.03, n)
    h = rng.uniform(0.0, 0.08, n)
    p = rng.normal(size=(n, 3)) * 0.2
    target = rng.normal(size=(n, 3)) * np.stack([r, r, h + r], 1) * 1.5
    v = target - p
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    size = np.stack([r, h, np.zeros(n)], 1).astype(np.float32)
    got = np.asarray(jax.jit(jax.vmap(render._ray_capsule))(
        size, p.astype(np.float32), v.astype(np.float32)))
    want = np.array([_capsule_reference(r[i], h[i], p[i], v[i]) for i in range(n)])
    dist_axis = np.linalg.norm(p - np.stack([0 * h, 0 * h, np.clip(p[:, 2], -h, h)], 1), axis=1)
    ok = dist_axis > r * 1.01  # origins outside the capsule
    hit_w, hit_g = np.isfinite(want) & ok, np.isfinite(got) & ok
    z = p[:, 2] + np.where(hit_w, want, 0.0) * v[:, 2]
    cap = hit_w & (np.abs(z) > h)
    far_cap = cap & (np.sign(z) != np.sign(p[:, 2])) & (np.abs(p[:, 2]) > h)
    assert hit_w.sum() > n // 5 and cap.sum() > n // 20 and far_cap.sum() >= 10, (
        hit_w.sum(), cap.sum(), far_cap.sum())
    # float32 decides only rays within rounding of tangent (the discriminant avoids
    # cancellation): the hit sets agree and the distances to well under a micrometre
    assert (hit_w != hit_g).mean() < 1e-3
    both = hit_w & hit_g
    np.testing.assert_allclose(got[both], want[both], atol=2e-6)
