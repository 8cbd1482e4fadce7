"""The eight tasks as data: which object, which phase, and what success means.

World frame: +x toward the wall, -x toward the robot (appendix A). In-hand targets are the
direction a body axis must point; symmetric objects list every equivalent body axis and the
angle error is the minimum over them.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

SUCCESS_DEG = 5.0

_VALVE_LEGS = tuple(
    (math.cos(a), math.sin(a), 0.0) for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3))


@dataclasses.dataclass(frozen=True)
class Task:
    name: str
    object: str
    kind: str  # "inhand" | "pickup" | "reposition"
    body_axes: tuple[tuple[float, float, float], ...] = ()  # symmetric candidates
    targets: tuple[tuple[float, float, float], ...] = ()  # acceptable world directions
    description: str = ""

    @property
    def action_size(self) -> int:
        return 16 if self.kind == "inhand" else 19


TASK_SPECS: dict[str, Task] = {
    t.name: t
    for t in (
        Task("valve_pose_a", "valve", "inhand", _VALVE_LEGS, ((1.0, 0.0, 0.0),),
             "3-pronged valve in the palm; some leg within 5 deg of +x (toward the wall)"),
        Task("valve_pose_b", "valve", "inhand", _VALVE_LEGS, ((-1.0, 0.0, 0.0),),
             "3-pronged valve in the palm; some leg within 5 deg of -x (toward the robot)"),
        Task("tpipe", "tpipe", "inhand", ((1.0, 0.0, 0.0),), ((-1.0, 0.0, 0.0),),
             "T-pipe in the palm; the stem (body +x) within 5 deg of -x"),
        Task("football", "football", "inhand", ((1.0, 0.0, 0.0),),
             ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),
             "toy football in the palm; its long axis within 5 deg of the x axis"),
        Task("pickup_valve", "valve", "pickup",
             description="pick the valve up from anywhere on the table"),
        Task("pickup_tpipe", "tpipe", "pickup",
             description="pick the T-pipe up from anywhere on the table"),
        Task("pickup_football", "football", "pickup",
             description="pick the football up from anywhere on the table"),
        Task("reposition_valve", "valve", "reposition",
             description="move the valve from anywhere on the table to the table centre "
                         "(appendix D)"),
    )
}

TASKS: tuple[str, ...] = tuple(TASK_SPECS)  # the paper's eight: what every-task loops cover

VALVE_PERIOD_DEG = 120.0  # the valve's legs repeat every 120 deg of yaw
VALVE_GOALS = 8


def valve_goal_yaws(n: int = VALVE_GOALS, target_deg: float = 180.0,
                    clearance_deg: float = 10.0) -> tuple[float, ...]:
    """Goal yaws (deg) of generated valve tasks, for prior data from many earlier tasks.

    A golden-ratio sequence over the valve's 120-deg period, so that every prefix (the
    first 1, 2, 4, ... tasks) spreads as evenly as any prefix can; yaws within
    `clearance_deg` of pose A (0) or of `target_deg` (pose B, which the scaling sweep learns)
    are skipped, so no generated task is either pose."""
    golden, out, k = (math.sqrt(5.0) - 1.0) / 2.0, [], 0
    while len(out) < n:
        k += 1
        yaw = round(VALVE_PERIOD_DEG * ((k * golden) % 1.0), 1)
        gaps = [abs((yaw - c + 60.0) % VALVE_PERIOD_DEG - 60.0)
                for c in (0.0, target_deg % VALVE_PERIOD_DEG)]
        if min(gaps) >= clearance_deg:
            out.append(yaw)
    return tuple(out)


VALVE_GOAL_TASKS: tuple[str, ...] = tuple(f"valve_goal_{i}" for i in range(VALVE_GOALS))
for _name, _yaw in zip(VALVE_GOAL_TASKS, valve_goal_yaws()):
    _rad = math.radians(_yaw)
    TASK_SPECS[_name] = Task(
        _name, "valve", "inhand", _VALVE_LEGS, ((math.cos(_rad), math.sin(_rad), 0.0),),
        f"3-pronged valve in the palm; some leg within 5 deg of yaw {_yaw:g} deg (generated "
        "goal; prior data for the prior_scaling sweep)")
ALL_TASKS: tuple[str, ...] = tuple(TASK_SPECS)  # the eight, then the generated goals


def get_task(name: str) -> Task:
    if name not in TASK_SPECS:
        raise ValueError(f"task={name!r} is unknown; allowed: {', '.join(TASKS)} or "
                         f"{VALVE_GOAL_TASKS[0]}..{VALVE_GOAL_TASKS[-1]}")
    return TASK_SPECS[name]


def goal_yaw(task: str) -> float:
    """The yaw (rad) that puts an in-hand task's body axis on its target for an object
    lying flat in the palm (angle error 0): what goal images are rendered at."""
    spec = get_task(task)
    if spec.kind != "inhand":
        raise ValueError(f"task={task!r} has no goal orientation; allowed: an in-hand task")
    (ax, ay, _), (tx, ty, _) = spec.body_axes[0], spec.targets[0]
    return math.atan2(ty, tx) - math.atan2(ay, ax)


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrices from unit quaternions (w, x, y, z), any leading shape."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def angle_error_deg(task: str, object_quat) -> jnp.ndarray:
    """Degrees between the task's body axis and its target direction, minimised over the
    object's symmetric axes and acceptable targets. `object_quat` is (..., 4), wxyz."""
    spec = get_task(task)
    if spec.kind != "inhand":
        raise ValueError(
            f"task={task!r} has no goal orientation; allowed: "
            f"{', '.join(t for t in TASKS if TASK_SPECS[t].kind == 'inhand')}")
    rot = quat_to_mat(jnp.asarray(object_quat, dtype=jnp.float32))
    axes = jnp.asarray(np.array(spec.body_axes, dtype=np.float32))  # (A, 3)
    targets = jnp.asarray(np.array(spec.targets, dtype=np.float32))  # (T, 3)
    world_axes = jnp.einsum("...ij,aj->...ai", rot, axes)  # (..., A, 3)
    dot = jnp.einsum("...ai,ti->...at", world_axes, targets)
    cross = jnp.cross(world_axes[..., :, None, :], targets)
    # atan2 keeps precision near 0 deg, where arccos of a float32 cosine does not.
    angle = jnp.arctan2(jnp.linalg.norm(cross, axis=-1), dot)
    return jnp.degrees(angle.min(axis=(-1, -2)))
