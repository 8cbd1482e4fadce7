"""Batched cameras in pure JAX: one ray per pixel against the scene's primitive geoms.

Conventions match MuJoCo's renderer after its bottom-up buffer is flipped: row 0 is the top
of the image, column 0 the left, rays pass through pixel centres, `fovy` is the vertical
field of view, the camera looks along its frame's -z with +y up. Depth is z-depth (metres
along the optical axis), 0 where nothing is hit, where the geom id is -1. Cameras see geom
groups 0-2 (collision-only geoms live in group 3); geoms whose rgba (or material) alpha is 0
are skipped, as `mj_ray` skips them. Shading: the geom's (material) colour times ambient plus
Lambertian diffuse light from the model's lights (treated as directional) and MuJoCo's
default headlight.

Works on any JAX backend and is vmappable over envs: `jax.vmap(render_camera, (None, 0,
None, None, None))`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.config import RENDER_METHODS, EnvConfig

VISIBLE_GROUPS = (0, 1, 2)
BACKGROUND = (0.12, 0.12, 0.14)
_INF = jnp.inf
_T = mujoco.mjtGeom


def _dot(a, b):
    """a . b over the last axis as multiply-adds: `@` on these 3-vectors becomes a batched
    `dot` under vmap, which XLA will not fuse with the arithmetic around it, so every
    (env, ray, geom) intermediate would round-trip through memory."""
    return sum(a[..., i] * b[..., i] for i in range(a.shape[-1]))


def _cross(a, b):
    return jnp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


def _rot_t(rot, x):
    """R^T x for rotations (..., 3, 3) and vectors (..., 3), as multiply-adds."""
    return jnp.stack([_dot(rot[..., :, i], x) for i in range(3)], -1)


def _rot(rot, x):
    """R x, as `_rot_t`."""
    return _dot(rot, x[..., None, :])


def _roots(a, b, det):
    """Both roots of a t^2 + 2 b t + c = 0 (a >= 0) given det = b^2 - a c, and whether
    they are real."""
    sq = jnp.sqrt(jnp.maximum(det, 0.0))
    inv_a = 1.0 / jnp.where(jnp.abs(a) < 1e-12, 1e-12, a)  # one division for both roots
    return (-b - sq) * inv_a, (-b + sq) * inv_a, det >= 1e-12


def _masked(t0, t1, ok):
    """Each root as is where real and >= 0, else inf."""
    return jnp.where(ok & (t0 >= 0), t0, _INF), jnp.where(ok & (t1 >= 0), t1, _INF)


def _sphere_roots(p, v, r):
    """Ray p + t v against the sphere |x| = r. The discriminant is formed as
    a r^2 - |v x p|^2 (Lagrange's identity), not b^2 - a c: the latter cancels two numbers
    of size |p|^2 ~ 0.2 m^2 in float32, which decides grazing pixels by rounding."""
    cr = _cross(v, p)
    a = _dot(v, v)
    return _masked(*_roots(a, _dot(v, p), a * r * r - _dot(cr, cr)))


def _circle_roots(p, v, r):
    """As `_sphere_roots` for the infinite cylinder x^2 + y^2 = r^2 (2-D cross product);
    -> (entry, exit, real) unmasked, for the capsule's cap choice."""
    a = _dot(v[:2], v[:2])
    cr = v[0] * p[1] - v[1] * p[0]
    return _roots(a, _dot(v[:2], p[:2]), a * r * r - cr * cr)


def _first(t0, t1):
    return jnp.where(jnp.isinf(t0), t1, t0)


def _safe_inv(b):
    return 1.0 / jnp.where(jnp.abs(b) < 1e-12, jnp.where(b < 0, -1e-12, 1e-12), b)


# Each intersector takes (size[3], local origin p[3], local unit direction v[3]) -> t.
def _ray_plane(s, p, v):
    t = -p[2] * _safe_inv(v[2])
    q = p[:2] + t * v[:2]
    ok = (v[2] <= -1e-12) & (t >= 0) & jnp.all((s[:2] <= 0) | (jnp.abs(q) <= s[:2]))
    return jnp.where(ok, t, _INF)


def _ray_sphere(s, p, v):
    return _first(*_sphere_roots(p, v, s[0]))


def _ray_capsule(s, p, v):
    """Side of the infinite cylinder within |z| <= h, else one end cap: the capsule lies
    inside the infinite cylinder of radius r, so a ray from outside can only reach the cap
    on the side where it enters that cylinder (or, starting inside it, the cap toward its
    origin). One sphere test instead of two (the capsules are most of the hand). Camera
    origins are outside every visible geom (true of the scene's cameras)."""
    r, h = s[0], s[1]
    entry, leave, crosses = _circle_roots(p, v, r)
    side = _first(*_masked(entry, leave, crosses))
    side = jnp.where(jnp.abs(p[2] + side * v[2]) <= h, side, _INF)
    inside = _dot(p[:2], p[:2]) <= r * r
    sign = jnp.where(inside, jnp.sign(p[2]),
                     jnp.sign(p[2] + jnp.where(crosses, entry, 0.0) * v[2]))
    cp = p - jnp.array([0.0, 0.0, 1.0]) * (sign * h)  # centre of that cap's sphere
    tc = _first(*_sphere_roots(cp, v, r))
    on_cap = (inside | crosses) & (sign * (p[2] + tc * v[2]) >= h) & (tc < side)
    return jnp.where(on_cap, tc, side)


def _ray_ellipsoid(s, p, v):
    inv = 1.0 / s  # scaled to the unit sphere (t is unchanged by the scaling)
    return _first(*_sphere_roots(inv * p, inv * v, 1.0))


def _ray_box(s, p, v):
    inv = _safe_inv(v)  # three divisions for the six faces
    t = jnp.concatenate([(s - p) * inv, -(s + p) * inv])
    face_axes = np.array([(1, 2), (0, 2), (0, 1)] * 2)
    q0 = p[face_axes[:, 0]] + t * v[face_axes[:, 0]]
    q1 = p[face_axes[:, 1]] + t * v[face_axes[:, 1]]
    ok = ((jnp.abs(q0) <= s[face_axes[:, 0]]) & (jnp.abs(q1) <= s[face_axes[:, 1]])
          & (t >= 0))
    return jnp.min(jnp.where(ok, t, _INF))


def _ray_cylinder(s, p, v):
    r, h = s[0], s[1]
    t = _first(*_masked(*_circle_roots(p, v, r)))
    t = jnp.where(jnp.abs(p[2] + t * v[2]) <= h, t, _INF)
    inv_z = _safe_inv(v[2])
    for sign in (1.0, -1.0):
        tc = (sign * h - p[2]) * inv_z
        q = p[:2] + tc * v[:2]
        ok = (tc >= 0) & (_dot(q, q) <= r * r) & (tc < t)
        t = jnp.where(ok, tc, t)
    return t


_RAY = {
    int(_T.mjGEOM_PLANE): _ray_plane,
    int(_T.mjGEOM_SPHERE): _ray_sphere,
    int(_T.mjGEOM_CAPSULE): _ray_capsule,
    int(_T.mjGEOM_ELLIPSOID): _ray_ellipsoid,
    int(_T.mjGEOM_CYLINDER): _ray_cylinder,
    int(_T.mjGEOM_BOX): _ray_box,
}


def _local_normal(gtype, s, q):
    """Outward normal at local hit point q of a geom of (traced) type `gtype`."""
    h = s[1]
    unit = lambda x: x / jnp.maximum(jnp.linalg.norm(x), 1e-12)
    plane = jnp.array([0.0, 0.0, 1.0])
    sphere = unit(q)
    capsule = unit(q - jnp.array([0.0, 0.0, jnp.clip(q[2], -h, h)]))
    ellipsoid = unit(q / jnp.square(s))
    on_cap = jnp.abs(jnp.abs(q[2]) - h) < 1e-5 * jnp.maximum(h, 1.0)
    cylinder = jnp.where(on_cap, jnp.array([0.0, 0.0, 1.0]) * jnp.sign(q[2]),
                         unit(q * jnp.array([1.0, 1.0, 0.0])))
    k = jnp.argmax(jnp.abs(q) / jnp.maximum(s, 1e-12))
    box = jnp.zeros(3).at[k].set(jnp.sign(q[k]))
    table = {
        int(_T.mjGEOM_PLANE): plane, int(_T.mjGEOM_SPHERE): sphere,
        int(_T.mjGEOM_CAPSULE): capsule, int(_T.mjGEOM_ELLIPSOID): ellipsoid,
        int(_T.mjGEOM_CYLINDER): cylinder, int(_T.mjGEOM_BOX): box,
    }
    out = plane
    for t, n in table.items():
        out = jnp.where(gtype == t, n, out)
    return out


@functools.lru_cache(maxsize=64)
def _groups(geom_type: bytes, geom_group: bytes, n: int) -> tuple:
    """Static per-type index lists of the geoms a camera may see."""
    gt = np.frombuffer(geom_type, dtype=np.int32)
    gg = np.frombuffer(geom_group, dtype=np.int32)
    visible = np.isin(gg, VISIBLE_GROUPS)
    out = []
    for t in _RAY:
        ids = np.flatnonzero(visible & (gt == t))
        if ids.size:
            out.append((t, ids))
    unsupported = set(np.unique(gt[visible]).tolist()) - set(_RAY)
    if unsupported:
        names = [mujoco.mjtGeom(t).name for t in unsupported]
        raise ValueError(f"geom types {names} cannot be rendered; allowed: plane, sphere, "
                         "capsule, ellipsoid, cylinder, box")
    return tuple(out)


def camera_id(m: mjx.Model, camera) -> int:
    if isinstance(camera, (int, np.integer)):
        if not 0 <= int(camera) < m.ncam:
            raise ValueError(f"camera={camera}; allowed: 0..{m.ncam - 1}")
        return int(camera)
    cid = mjx.name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cid < 0:
        names = [mjx.id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]
        raise ValueError(f"camera={camera!r}; allowed: {', '.join(names)}")
    return cid


def camera_rays(m: mjx.Model, d: mjx.Data, cid: int, height: int, width: int):
    """World origin (3,), unit ray directions (H, W, 3), and each ray's cosine with the
    optical axis (H, W) for pixel centres."""
    tan_y = jnp.tan(jnp.deg2rad(m.cam_fovy[cid]) / 2)
    tan_x = tan_y * width / height
    u = (jnp.arange(width) + 0.5) / width * 2 - 1
    w = 1 - (jnp.arange(height) + 0.5) / height * 2
    local = jnp.stack(jnp.broadcast_arrays(u[None, :] * tan_x, w[:, None] * tan_y,
                                           -jnp.ones((height, width))), -1)
    norm = jnp.linalg.norm(local, axis=-1, keepdims=True)
    dirs = (local / norm) @ d.cam_xmat[cid].T
    return d.cam_xpos[cid], dirs, 1.0 / norm[..., 0]


def _nearest_by_type(groups, m, d, origin, rays, alive):
    """Nearest hit per geom type as one (ray, geom) array each, reduced over the geoms
    (XLA can fuse each type's tests into its reduction), then over the few types."""
    best_t, best_id = [], []
    for t, idx in groups:
        rot = d.geom_xmat[idx]  # (G, 3, 3)
        p_loc = _rot_t(rot, origin - d.geom_xpos[idx])  # R^T (o - x), (G, 3)
        v_loc = _rot_t(rot[None], rays[:, None])  # (R, G, 3)
        fn = jax.vmap(jax.vmap(_RAY[t], (0, 0, 0)), (None, None, 0))
        dist = jnp.where(alive[idx][None], fn(m.geom_size[idx], p_loc, v_loc), _INF)
        k = jnp.argmin(dist, axis=1)
        best_t.append(jnp.min(dist, axis=1))
        best_id.append(jnp.asarray(idx, jnp.int32)[k])
    best_t, best_id = jnp.stack(best_t, 1), jnp.stack(best_id, 1)  # (R, types)
    k = jnp.argmin(best_t, axis=1)
    return jnp.min(best_t, axis=1), jnp.take_along_axis(best_id, k[:, None], 1)[:, 0]


def _nearest_by_loop(groups, m, d, origin, rays, alive):
    """Nearest hit as a loop over geoms (types in a fixed order, geoms in ascending id)
    carrying each ray's nearest distance and id: every step is one elementwise pass over
    the rays, so no (ray, geom) intermediate exists. Strict `<` keeps the first of equal
    distances, as argmin does in `_nearest_by_type`."""
    n = rays.shape[0]
    carry = (jnp.full((n,), _INF), jnp.full((n,), -1, jnp.int32))
    for t, idx in groups:
        fn = jax.vmap(_RAY[t], (None, None, 0))
        ids = jnp.asarray(idx, jnp.int32)

        def body(i, c, fn=fn, ids=ids):
            g = ids[i]
            rot = d.geom_xmat[g]
            p_loc = _rot_t(rot, origin - d.geom_xpos[g])
            v_loc = _rot_t(rot[None], rays)
            dist = jnp.where(alive[g], fn(m.geom_size[g], p_loc, v_loc), _INF)
            closer = dist < c[0]
            return jnp.where(closer, dist, c[0]), jnp.where(closer, g, c[1])

        carry = jax.lax.fori_loop(0, len(idx), body, carry)
    return carry


_NEAREST = {"reduce": _nearest_by_type, "loop": _nearest_by_loop}
assert tuple(_NEAREST) == RENDER_METHODS  # env configs validate against the same names


def render_camera(m: mjx.Model, d: mjx.Data, camera, height: int, width: int, *,
                  method: str = EnvConfig.render_method):
    """-> (rgb uint8[H, W, 3], depth float32[H, W], geom_id int32[H, W]) for one camera.
    `method` picks how the nearest hit is found ("loop": a loop over geoms carrying each
    ray's nearest hit, one elementwise pass per geom; "reduce": per-type (ray, geom) arrays
    reduced over geoms, which on a GPU go through memory); both give the same images."""
    if method not in _NEAREST:
        raise ValueError(f"method={method!r}; allowed: {', '.join(_NEAREST)}")
    cid = camera_id(m, camera)
    groups = _groups(np.asarray(m.geom_type, np.int32).tobytes(),
                     np.asarray(m.geom_group, np.int32).tobytes(), m.ngeom)
    origin, dirs, cos_axis = camera_rays(m, d, cid, height, width)
    rays = dirs.reshape(-1, 3)

    matid = jnp.asarray(m.geom_matid)
    rgba = jnp.where((matid >= 0)[:, None], m.mat_rgba[jnp.maximum(matid, 0)], m.geom_rgba)
    alive = rgba[:, 3] > 0

    t_hit, gid = _NEAREST[method](groups, m, d, origin, rays, alive)
    hit = jnp.isfinite(t_hit)
    gid = jnp.where(hit, gid, -1)

    g = jnp.maximum(gid, 0)
    t_safe = jnp.where(hit, t_hit, 0.0)
    point = origin + t_safe[:, None] * rays
    rot = d.geom_xmat[g]
    q = _rot_t(rot, point - d.geom_xpos[g])
    gtype = jnp.asarray(np.asarray(m.geom_type, np.int32))[g]
    n_loc = jax.vmap(_local_normal)(gtype, m.geom_size[g], q)
    normal = _rot(rot, n_loc)
    normal = jnp.where((_dot(normal, rays) > 0)[:, None], -normal, normal)

    # MuJoCo's default headlight (ambient 0.1, diffuse 0.4 along the view) plus model lights.
    head = 0.1 + 0.4 * jnp.maximum(-_dot(normal, rays), 0.0)
    light = jnp.sum(m.light_ambient, 0)
    to_light = -m.light_dir / jnp.linalg.norm(m.light_dir, axis=-1, keepdims=True)
    lambert = jnp.maximum(normal @ to_light.T, 0.0)  # (R, L)
    shade = light[None] + lambert @ m.light_diffuse + head[:, None]  # (R, 3)
    colour = jnp.clip(rgba[g, :3] * shade, 0.0, 1.0)
    colour = jnp.where(hit[:, None], colour, jnp.asarray(BACKGROUND))

    rgb = (colour * 255.0 + 0.5).astype(jnp.uint8).reshape(height, width, 3)
    depth = jnp.where(hit, t_safe * cos_axis.reshape(-1), 0.0).reshape(height, width)
    return rgb, depth.astype(jnp.float32), gid.astype(jnp.int32).reshape(height, width)
