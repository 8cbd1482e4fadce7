"""Ground-truth rewards and success, as named, scaled terms (each logged in metrics).

In-hand tasks (the upper bound that learned VICE rewards are judged against):
  orientation = -angle_error / 180            (per step, in [-1, 0])
  progress    = previous angle - current angle (degrees per control step)
  success     = 1 when the success criterion holds
  drop        = 1 on the step the object leaves the palm (the episode terminates), scaled
                -100: the worst orientation (-1 a step) for a whole episode, and for ever
                at the agent's discount 0.99 (the critic bootstraps through the time limit,
                not through a drop). A drop ends the negative orientation terms, so a
                smaller charge makes dropping the cheapest way out of a badly turned start:
                at -20, dropping at once out-scored 100 steps of holding still for every
                valve start more than 36 deg off, and on the T-pipe random actions (which
                drop it) out-scored holding it, -32 vs -50
                (analysis/references/tpipe-drop20.json)
Pick-up tasks: reach = -|object - palm centre| (m), lift = clip(height, 0, 0.1) / 0.1, success.
reposition_valve (appendix D): distance = |object_xy - table centre| (m) with scale -10 over
a 100-step (10 s) episode, so the return is -10 x the sum of distances. Starts are uniform in
a 24 cm square (mean distance 9.2 cm), so leaving the valve where it lies scores about -92 on
average; bringing it to the centre within about 1.5 s and keeping it within 1.5 cm scores
about -20, the paper's "solved" level. Success: within 2 cm of the centre. Beyond appendix D,
which does not say:
  reach     = previous - current palm-to-object distance (m per step), scale 10: the hand's
              approach pays before the valve moves (a 1 s planning horizon, or an early
              critic, sees nothing else until contact). It telescopes to 10 x (first - last
              distance), a point or two an episode, so -20 still means solved.
  off_table = the object's distance from the centre (m) on the step it leaves the table (a
              square of +-TABLE_EDGE; the episode ends there), scale -1000: 100 steps of
              staying put where it left, so pushing the valve away never beats leaving it.
              The table is a plane to the physics; without an edge one policy pushed valves
              68 cm out and the distance term had no bound.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.tasks import SUCCESS_DEG, Task, angle_error_deg

DEFAULT_SCALES = {
    "inhand": {"orientation": 1.0, "progress": 0.1, "success": 1.0, "drop": -100.0},
    "pickup": {"reach": 1.0, "lift": 1.0, "success": 1.0},
    "reposition": {"distance": -10.0, "reach": 10.0, "off_table": -1000.0},
}

# In-palm region, in the palm frame (x along the fingers, z = height above the palm face).
IN_PALM_XY = (0.08, 0.07)
IN_PALM_Z = (-0.005, 0.08)
DROP_XY = 0.12
DROP_Z = (-0.03, 0.15)
REST_SPEED = 0.05  # m/s: "rests in the palm"
LIFT_HEIGHT = 0.10  # pick-up success: object centre at least this high above the table ...
HOLD_DISTANCE = 0.07  # ... and this close to the palm centre
CENTRE_TOLERANCE = 0.02
TABLE_EDGE = 0.2  # reposition: the table's half-size (m); starts lie within +-0.18 at most


def scales(task: Task, overrides: tuple[tuple[str, float], ...]) -> dict[str, float]:
    out = dict(DEFAULT_SCALES[task.kind])
    for name, value in overrides:
        if name not in out:
            raise ValueError(f"reward_scales key {name!r} is not a term of task "
                             f"{task.name!r}; allowed: {', '.join(out)}")
        out[name] = float(value)
    return out


def _in_palm(meas: dict):
    rel = meas["obj_in_palm_frame"]
    return ((jnp.abs(rel[0]) < IN_PALM_XY[0]) & (jnp.abs(rel[1]) < IN_PALM_XY[1])
            & (rel[2] > IN_PALM_Z[0]) & (rel[2] < IN_PALM_Z[1]))


def at_rest_in_palm(meas: dict):
    """The goal-independent half of in-hand success: in the palm region and at rest. With
    the object's orientation it is all an in-hand reward needs of a state, so replay rows
    that store both can be rewarded for another pose of the same object."""
    return _in_palm(meas) & (jnp.linalg.norm(meas["obj_vel"]) < REST_SPEED)


def _inhand_terms(angle, prev_angle, at_rest, dropped) -> dict:
    success = (angle <= SUCCESS_DEG) & at_rest
    return {"orientation": -angle / 180.0, "progress": prev_angle - angle,
            "success": success.astype(jnp.float32), "drop": dropped.astype(jnp.float32)}


def _inhand(task: Task, meas: dict, info: dict):
    rel = meas["obj_in_palm_frame"]
    angle = angle_error_deg(task.name, meas["obj_quat"])
    held = ((jnp.abs(rel[0]) < DROP_XY) & (jnp.abs(rel[1]) < DROP_XY)
            & (rel[2] > DROP_Z[0]) & (rel[2] < DROP_Z[1]))
    dropped = ~held
    terms = _inhand_terms(angle, info.get("prev_angle", angle), at_rest_in_palm(meas),
                          dropped)
    metrics = {"success": terms["success"], "angle_error": angle,
               "in_palm": _in_palm(meas).astype(jnp.float32)}
    return terms, metrics, dropped, {"prev_angle": angle}


def inhand_reward(task: Task, scale: dict[str, float], prev_quat, quat, at_rest, dropped):
    """The in-hand reward `evaluate` gives a step from an object at `prev_quat` to one at
    `quat` (`at_rest`: `at_rest_in_palm` of the new state; `dropped`: the step ended the
    episode): the same terms, from stored quantities instead of a physics state. Leaves
    may carry leading batch axes."""
    angle = angle_error_deg(task.name, quat)
    terms = _inhand_terms(angle, angle_error_deg(task.name, prev_quat),
                          jnp.asarray(at_rest) > 0.5, jnp.asarray(dropped) > 0.5)
    return sum(scale[k] * v for k, v in terms.items())


def _pickup(task: Task, meas: dict, info: dict):
    com = meas["obj_com"]
    dist = jnp.linalg.norm(com - meas["palm_center"])
    height = com[2] - meas["rest_height"]
    success = (com[2] >= LIFT_HEIGHT) & (dist <= HOLD_DISTANCE)
    terms = {"reach": -dist, "lift": jnp.clip(height, 0.0, 0.1) / 0.1,
             "success": success.astype(jnp.float32)}
    metrics = {"success": success.astype(jnp.float32), "palm_distance": dist,
               "height": height}
    return terms, metrics, jnp.zeros((), bool), {}


def _palm_reach(meas: dict):
    return jnp.linalg.norm(meas["obj_com"] - meas["palm_center"])


def _reposition(task: Task, meas: dict, info: dict):
    dist = jnp.linalg.norm(meas["obj_com"][:2])
    success = dist < CENTRE_TOLERANCE
    off = jnp.any(jnp.abs(meas["obj_com"][:2]) > TABLE_EDGE)
    reach = _palm_reach(meas)
    terms = {"distance": dist, "reach": info.get("prev_reach", reach) - reach,
             "off_table": off * dist}
    # the valve's speed tells a fling (a contact event: > 0.5 m/s within a step) from a
    # push (the wrist moves at most 0.2 m/s) on the step it leaves the table
    metrics = {"success": success.astype(jnp.float32), "centre_distance": dist,
               "palm_distance": reach, "object_speed": jnp.linalg.norm(meas["obj_vel"])}
    return terms, metrics, off, {"prev_reach": reach}


_KINDS = {"inhand": _inhand, "pickup": _pickup, "reposition": _reposition}


def evaluate(task: Task, scale: dict[str, float], meas: dict, info: dict):
    """-> (reward, done, metrics incl. reward/<term>, info updates)."""
    terms, metrics, done, new_info = _KINDS[task.kind](task, meas, info)
    weighted = {k: scale[k] * v for k, v in terms.items()}
    reward = sum(weighted.values())
    metrics = {**metrics, **{f"reward/{k}": v for k, v in weighted.items()}}
    return reward, done.astype(jnp.float32), metrics, new_info


# the info keys the rewards carry from step to step (previous angle / palm distance)
INFO_KEYS = ("prev_angle", "prev_reach")


def initial_info(task: Task, meas: dict) -> dict:
    if task.kind == "inhand":
        return {"prev_angle": angle_error_deg(task.name, meas["obj_quat"])}
    if task.kind == "reposition":
        return {"prev_reach": _palm_reach(meas)}
    return {}


def initial_metrics(task: Task, scale: dict[str, float], meas: dict) -> dict:
    """Metrics of the reset state, with the same keys as `evaluate` (Brax wrappers need it)."""
    _, _, metrics, _ = evaluate(task, scale, meas, initial_info(task, meas))
    return {k: jnp.zeros_like(v) if k.startswith("reward/") else v
            for k, v in metrics.items()}
