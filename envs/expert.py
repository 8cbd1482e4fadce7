"""Scripted palm-down pick-up controller ("scoop and fist") for the REBOOT hand scene.

Strategy (all phases open-loop in time, except that the wrist is centred over the object):

1. Approach (t < T_DESC): the wrist target moves at full speed (2 cm / step) over the
   object's centre of mass at z = 0.2 while the fingers and thumb preshape into a hook whose
   tips hang at table level (tip centre 8 mm above the table) just outside the object's
   largest possible extent.
2. Descend (T_DESC <= t < T_SQ): the palm comes straight down to a per-object height (palm
   face 6 cm above the table for valve/T-pipe, 6.5 cm for the football: the fingers are 10.8 cm
   long, so a lower palm would drive the finger links through the table).
3. Sweep (T_SQ <= t < T_SQ + N_SQ): fingertips (3 fingers from +x, thumb from -x) slide
   along the table surface towards the object's centre (each tip on a straight Cartesian line
   at fixed height, solved by a planar MCP/PIP IK with DIP = 0.6 PIP). The target passes
   2.5 cm beyond the object's outer surface towards its centre, so the position servos squeeze;
   the hooked, inward-pointing distal links get under the rounded edges of the object and
   wedge it off the table onto the fingers.
4. Fist (next N_FIST steps): the wrist rises 2 cm while all digits blend to a closed hand
   (a tight fist for the thin valve/T-pipe, a looser wrap for the 6.8 cm football, which a
   tight fist would squeeze out like soap). The curling fingers carry the object up
   into the palm, where it ends pressed between the palm face and the finger/thumb links: a
   cage grasp, held by the palm, not balanced on fingertips.
5. Lift: the wrist target rises to z = 0.25 and holds.

Why this and not a pinch: a two-sided fingertip pinch of a 2.2 cm thick star or T shape at
mid-height is fragile (the tips slide over/under the rounded capsules, and the object pivots or
slides out sideways on the lift). Scooping from table level and closing into a fist turns the
grasp into a cage whose stability no longer depends on fingertip placement. The sideways
squeeze-out during the sweep was the remaining failure; it is what the object friction of 1.5
(scene.OBJECT_FRICTION) fixes.

All finger targets depend only on t (lookup tables computed with numpy at import); the wrist
xy target follows the object's current centre of mass during approach/descent (the object is
untouched then) and is held (zero xy action) from the sweep on, so no extra state is needed.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from envs import scene
from envs.config import EnvConfig
from envs.rewards import HOLD_DISTANCE, LIFT_HEIGHT

N_STEPS = 70  # control steps per episode
WRIST_STEP = 0.02  # metres of wrist-target motion per unit action per control step
SUBSTEPS = EnvConfig().substeps  # physics steps per control step, as in the env

# Finger base (flexion-0 axis) height in the palm frame and its x offset from the palm centre.
_BASE_Z = -scene.PALM_FACE + 0.002
_BASE_X = scene.FINGER_BASE["middle"][0]
_DIP_RATIO = 0.6  # DIP = 0.6 * PIP while sweeping (human-like coupling)

# Per-object grasp parameters.
#   palm_face: palm face height above the table during the sweep
#   tip_z: fingertip-centre height during the sweep
#   reach: tip start distance from the object's COM (its largest extent + ~2 cm clearance)
#   inside: where the tip target ends, distance from the COM (negative = beyond the centre)
#   fist: final (abd, MCP, PIP, DIP) of every digit
GRASP = {
    "valve": dict(palm_face=0.06, tip_z=0.008, reach=0.086, inside=0.025,
                  fist=(0.0, 2.0, 1.7, 1.5)),
    "tpipe": dict(palm_face=0.06, tip_z=0.008, reach=0.10, inside=0.025,
                  fist=(0.0, 2.0, 1.7, 1.5)),
    "football": dict(palm_face=0.065, tip_z=0.008, reach=0.09, inside=0.025,
                     fist=(0.0, 1.2, 1.2, 0.9)),
}
T_DESC, T_SQ, N_SQ, N_FIST = 12, 22, 8, 8
LIFT1 = 0.02  # wrist rise during the fist phase
LIFT_Z = 0.25  # final wrist height


# ----------------------------------------------------------------------------- finger IK
def finger_fk(q) -> np.ndarray:
    """Tip (x, z) of a finger in its base frame (x along the finger, z up = away from the
    palm face at roll 0) for flexions q = (MCP, PIP, DIP)."""
    th = np.cumsum(q)
    x = sum(l * np.cos(a) for l, a in zip(scene.LINK_LEN, th))
    z = -sum(l * np.sin(a) for l, a in zip(scene.LINK_LEN, th))
    return np.array([x, z])


def finger_ik(x: float, z: float, dip_ratio: float = _DIP_RATIO, iters: int = 200):
    """(abd, MCP, PIP, DIP) putting the tip at (x, z) in the base frame with DIP = ratio*PIP.

    Projected damped Gauss-Newton over (MCP, PIP) inside the joint ranges (numpy; run at
    import). Returns the joint vector and the residual distance."""
    lo = np.array([scene.JOINT_RANGE[1][0], scene.JOINT_RANGE[2][0]])
    hi = np.array([scene.JOINT_RANGE[1][1],
                   min(scene.JOINT_RANGE[2][1], scene.JOINT_RANGE[3][1] / dip_ratio)])
    goal = np.array([x, z])
    best = None
    for q0 in ((0.8, 1.0), (0.2, 1.5), (1.4, 0.6)):
        q = np.array(q0, float)
        for _ in range(iters):
            f = lambda v: finger_fk((v[0], v[1], dip_ratio * v[1]))
            r = f(q) - goal
            eps = 1e-6
            jac = np.stack([(f(q + eps * e) - f(q)) / eps for e in np.eye(2)], axis=1)
            dq = np.linalg.solve(jac.T @ jac + 1e-6 * np.eye(2), -jac.T @ r)
            q = np.clip(q + dq, lo, hi)
        err = float(np.linalg.norm(f(q) - goal))
        if best is None or err < best[1] - 1e-9:
            best = (q, err)
    q, err = best
    return np.array([0.0, q[0], q[1], dip_ratio * q[1]]), err


def _com_offset(object_name: str) -> np.ndarray:
    """Body-frame centre of mass (capsule masses are equal, so the mean of their centres)."""
    caps = scene.OBJECT_SPECS[object_name].capsules
    return np.mean([0.5 * (np.array(ft[:3]) + np.array(ft[3:])) for ft, _ in caps], axis=0)


@functools.lru_cache(maxsize=None)
def schedule(object_name: str):
    """Numpy tables for one object: finger ctrl targets (N_STEPS, 16) in radians, wrist z goal
    (N_STEPS,), and the palm-origin height during the sweep."""
    g = GRASP[object_name]
    palm_z = g["palm_face"] + scene.PALM_FACE  # palm origin height
    zr = g["tip_z"] - (palm_z + _BASE_Z)  # tip height in the finger base frame
    x_start = g["reach"] - _BASE_X  # tip x in the base frame (same for fingers and thumb)
    x_end = g["inside"] - _BASE_X
    fist = np.array(g["fist"])
    fingers = np.zeros((N_STEPS, 16))
    wrist_z = np.zeros(N_STEPS)
    t1 = T_SQ + N_SQ
    t_up = t1 + N_FIST + 2
    for t in range(N_STEPS):
        s = float(np.clip((t - T_SQ) / N_SQ, 0.0, 1.0)) if t >= T_SQ else 0.0
        q, _ = finger_ik(x_start + (x_end - x_start) * s, zr)
        z = 0.2 if t < T_DESC else palm_z
        if t >= t1:
            s2 = min(1.0, (t - t1 + 1) / N_FIST)
            q = q + (fist - q) * s2
            z = palm_z + LIFT1 * s2
        if t >= t_up:
            z = LIFT_Z
        fingers[t] = np.tile(q, 4)
        wrist_z[t] = z
    return fingers, wrist_z, palm_z


def _ctrl_ranges():
    lo, hi = [], []
    for n in scene.FINGER_NAMES:
        rng = scene.THUMB_RANGE if n == "thumb" else scene.JOINT_RANGE
        lo += [r[0] for r in rng]
        hi += [r[1] for r in rng]
    return np.array(lo), np.array(hi)


_CTRL_LO, _CTRL_HI = _ctrl_ranges()


@functools.lru_cache(maxsize=None)
def _action_tables(object_name: str):
    fingers, wrist_z, _ = schedule(object_name)
    a = 2.0 * (fingers - _CTRL_LO) / (_CTRL_HI - _CTRL_LO) - 1.0
    return (np.clip(a, -1.0, 1.0).astype(np.float32), wrist_z.astype(np.float32),
            _com_offset(object_name).astype(np.float32))


def _quat_rotate(q, v):
    w, x, y, z = q[0], q[1], q[2], q[3]
    u = jnp.stack([x, y, z])
    return v + 2.0 * jnp.cross(u, jnp.cross(u, v) + w * v)


def pickup_action(object_name: str, t, object_pos, object_quat, wrist_target,
                  wrist_step: float = WRIST_STEP) -> jax.Array:
    """(19,) action in [-1, 1]: a[0:3] wrist-target deltas (x 0.02 m), a[3:19] finger targets
    mapped from [-1, 1] to the actuator ctrlranges. Pure jnp; vmappable and jittable (object_name
    is static). object_pos/quat: the object body pose (xpos, wxyz); wrist_target: ctrl[0:3]."""
    fa, wz, com_off = _action_tables(object_name)
    ti = jnp.clip(jnp.asarray(t, jnp.int32), 0, N_STEPS - 1)
    com = jnp.asarray(object_pos) + _quat_rotate(jnp.asarray(object_quat), jnp.asarray(com_off))
    wrist_target = jnp.asarray(wrist_target)
    goal_z = jnp.asarray(wz)[ti]
    a_xy = jnp.clip((com[:2] - wrist_target[:2]) / wrist_step, -1.0, 1.0)
    a_xy = jnp.where(ti < T_SQ, a_xy, 0.0)  # hold xy once the fingers are on the object
    a_z = jnp.clip((goal_z - wrist_target[2]) / wrist_step, -1.0, 1.0)
    return jnp.concatenate([a_xy, a_z[None], jnp.asarray(fa)[ti]]).astype(jnp.float32)


# ------------------------------------------------------------------- C MuJoCo evaluation
def random_start(seed: int):
    """The benchmark's random start: object xy ~ U[-0.12, 0.12]^2, yaw ~ U[0, 2pi), flipped
    (pi about body x) with p = 0.5; returns (xy, quat wxyz). The caller places the object at
    rest height + 0.01 and settles 0.5 s with the hand open (neutral) at wrist (0, 0, 0.2)."""
    import mujoco

    rng = np.random.default_rng(seed)
    ox, oy = rng.uniform(-0.12, 0.12, 2)
    yaw = rng.uniform(0.0, 2.0 * math.pi)
    flip = rng.uniform() < 0.5
    q_yaw = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    q_flip = np.array([0.0, 1.0, 0.0, 0.0]) if flip else np.array([1.0, 0.0, 0.0, 0.0])
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, q_yaw, q_flip)
    return np.array([ox, oy]), quat


def evaluate_mujoco(object_name: str, seeds, verbose: bool = False, return_details=False):
    """Success rate of pickup_action over the given seeds in C MuJoCo, applying the env's action
    convention exactly (wrist target += 0.02 a, clipped to WRIST_RANGE; roll target 0; finger
    targets mapped linearly from [-1, 1] to ctrlrange; 10 substeps per control step, 70 steps).
    Success: object COM (xipos) z >= 0.10 and within 0.07 m of site palm_center at the end."""
    import mujoco

    spec = scene.OBJECT_SPECS[object_name]
    model = scene.load_model(object_name)
    obj_id = model.body("object").id
    palm_site = model.site("palm_center").id
    lo = model.actuator_ctrlrange[:, 0].copy()
    hi = model.actuator_ctrlrange[:, 1].copy()
    wlo = np.array([r[0] for r in scene.WRIST_RANGE[:3]])
    whi = np.array([r[1] for r in scene.WRIST_RANGE[:3]])
    neutral = np.array(list(scene.NEUTRAL_FINGERS) * 3 + list(scene.NEUTRAL_THUMB))
    policy = jax.jit(functools.partial(pickup_action, object_name))
    results = []
    for seed in seeds:
        data = mujoco.MjData(model)
        xy, quat = random_start(seed)
        data.qpos[20:23] = [xy[0], xy[1], spec.rest_height + 0.01]
        data.qpos[23:27] = quat
        data.qpos[0:4] = [0.0, 0.0, 0.2, 0.0]
        data.qpos[4:20] = neutral
        data.ctrl[0:4] = [0.0, 0.0, 0.2, 0.0]
        data.ctrl[4:20] = neutral
        for _ in range(50):  # 0.5 s settle
            mujoco.mj_step(model, data)
        for t in range(N_STEPS):
            a = np.asarray(policy(np.int32(t), data.xpos[obj_id].copy(),
                                  data.xquat[obj_id].copy(), data.ctrl[0:3].copy()))
            a = np.clip(a, -1.0, 1.0)
            data.ctrl[0:3] = np.clip(data.ctrl[0:3] + WRIST_STEP * a[0:3], wlo, whi)
            data.ctrl[3] = 0.0
            data.ctrl[4:20] = lo[4:20] + 0.5 * (a[3:19] + 1.0) * (hi[4:20] - lo[4:20])
            for _ in range(SUBSTEPS):
                mujoco.mj_step(model, data)
        obj = data.xipos[obj_id]
        dist = float(np.linalg.norm(obj - data.site_xpos[palm_site]))
        ok = bool(obj[2] >= LIFT_HEIGHT and dist <= HOLD_DISTANCE
                  and np.all(np.isfinite(data.qpos)))
        results.append((seed, ok, round(dist, 3), round(float(obj[2]), 3)))
        if verbose and not ok:
            print(f"  {object_name} seed {seed}: FAIL dist={dist:.3f} z={obj[2]:.3f}")
    rate = float(np.mean([r[1] for r in results]))
    return (rate, results) if return_details else rate
