"""MJCF of the hand/arm scene, built from primitives so MJX's JAX backend collides it fast.

Frames (world): +x points to the wall, -x to the robot, +z up; the table top is z = 0.
The wrist carries the palm through three slides (x, y, z: the arm's end-effector position)
and a roll hinge about world x. At roll 0 the palm faces down (-z), at roll pi it faces up.
Three fingers leave the palm's front edge along +x; the thumb leaves its back edge along -x
and curls toward the palm face, so it opposes the fingers. Every finger has one abduction
joint (about the palm normal) and three flexion joints; positive flexion curls toward the
palm face.

Collision filtering (contype/conaffinity bits): object=1, hand=2, table=4. Hand links
touch the object and the object touches the table; fingertip spheres touch the table through
explicit low-friction pairs (smooth caps that can sweep along it); nothing in the hand touches itself. Hot pairs are capsule-capsule, capsule-plane and
sphere-plane only (no box or mesh collisions, which MJX runs as slow convex routines).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import mujoco

OBJECTS = ("valve", "tpipe", "football")

# Palm: a 10 cm x 9 cm plate; collision is three capsules along x, the outer two proud of
# the centre one by 4 mm so the face is a shallow cup that keeps round objects from rolling.
PALM_HALF = (0.05, 0.045, 0.011)
PALM_CAPSULE_Y = (-0.03, 0.0, 0.03)
PALM_CAPSULE_R = 0.012
PALM_FACE = PALM_HALF[2]  # distance of the palm face plane from the palm origin

FINGER_NAMES = ("index", "middle", "ring", "thumb")
FINGER_BASE = {  # (x, y) of the abduction joint in the palm frame; thumb points to -x
    "index": (0.055, -0.03),
    "middle": (0.055, 0.0),
    "ring": (0.055, 0.03),
    "thumb": (-0.055, 0.0),
}
LINK_LEN = (0.045, 0.035, 0.028)
LINK_R = (0.0105, 0.0095, 0.0085)
LINK_MASS = (0.035, 0.025, 0.018)
# Joint ranges (rad): abduction, MCP flex, PIP flex, DIP flex.
JOINT_RANGE = ((-0.35, 0.35), (-0.3, 2.0), (-0.1, 1.7), (-0.1, 1.5))
THUMB_RANGE = ((-0.5, 0.5), (-0.3, 2.0), (-0.1, 1.7), (-0.1, 1.5))
# Dynamixel-like position servos: stiff, torque-limited, geared (armature).
FINGER_KP = 3.0
FINGER_FORCE = 1.2
THUMB_KP = 6.0  # the thumb alone opposes three fingers, so its servo is the strong one
THUMB_FORCE = 3.6
FINGER_DAMPING = 0.08
FINGER_ARMATURE = 0.002

WRIST_RANGE = ((-0.2, 0.2), (-0.2, 0.2), (0.02, 0.40), (-0.1, math.pi + 0.1))
WRIST_KP = (8000.0, 8000.0, 8000.0, 60.0)
WRIST_KV_DAMPING = (400.0, 400.0, 400.0, 6.0)
WRIST_FORCE = (100.0, 100.0, 100.0, 20.0)  # an arm's end-effector force limit (N)
TIP_TABLE_FRICTION = 0.3  # fingertips slide on the table (smooth caps), so they can sweep
# Sliding friction of the objects (rubber-coated / soft-plastic hand-held objects). Contacts take
# the larger of the two geoms' values, so this sets object-finger, object-palm and object-table
# friction; 1.5 keeps the scooped object from being squeezed out sideways by the closing fingers.
OBJECT_FRICTION = 1.5
# Velocity damping of the free object (N s/m and N m s/rad): a stand-in for air drag and
# rolling resistance (linear time constant ~100 s, angular ~0.1 s). Without it, an object
# flicked into a fast tumble gains energy under explicit Euler's gyroscopic term and
# diverges (seen as NaN resets in long random-action pick-up rollouts).
OBJECT_DAMPING = 0.001
# Contacts MJX passes to the constraint solver. Without a cap every candidate pair is a slot
# (valve 55, T-pipe 38, football 21: 4 rows each, active or not); C MuJoCo counts at most 21
# *active* contacts during the scripted pick-ups and 14 during random in-hand play, so a cap
# of 32 (MJX keeps the most-penetrating ones) drops only rows that carry no force.
MAX_CONTACTS = 32

NEUTRAL_FINGERS = (0.0, 0.35, 0.35, 0.25)  # open-palm cup: abduction, MCP, PIP, DIP
NEUTRAL_THUMB = (0.0, 0.35, 0.35, 0.25)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """Collision capsules (fromto in the body frame, radius), the visual and the mass."""

    name: str
    rgba: tuple[float, float, float, float]
    capsules: tuple[tuple[tuple[float, ...], float], ...]
    mass: float
    visual: str  # extra visual-only geoms (MJCF)
    rest_height: float  # body origin height above a flat support when lying flat


def _valve() -> ObjectSpec:
    leg, r = 0.055, 0.011
    caps = tuple(
        ((0.0, 0.0, 0.0, leg * math.cos(a), leg * math.sin(a), 0.0), r)
        for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3)
    )
    visual = (
        '<geom name="valve_hub" type="cylinder" size="0.018 0.012" group="1" contype="0" '
        'conaffinity="0" mass="0" material="valve"/>'
    )
    return ObjectSpec("valve", (0.48, 0.18, 0.70, 1.0), caps, 0.10, visual, r)


def _tpipe() -> ObjectSpec:
    r = 0.012
    caps = (
        ((0.0, -0.045, 0.0, 0.0, 0.045, 0.0), r),  # crossbar along body y
        ((0.0, 0.0, 0.0, 0.075, 0.0, 0.0), r),  # stem along body +x
    )
    return ObjectSpec("tpipe", (0.06, 0.06, 0.06, 1.0), caps, 0.12, "", r)


def _football() -> ObjectSpec:
    r, half = 0.034, 0.036
    caps = (((-half, 0.0, 0.0, half, 0.0, 0.0), r),)
    visual = (
        f'<geom name="football_shell" type="ellipsoid" size="{half + r:.4f} {r + 0.001:.4f} '
        f'{r + 0.001:.4f}" group="1" contype="0" conaffinity="0" mass="0" material="football"/>'
    )
    return ObjectSpec("football", (0.12, 0.32, 0.85, 1.0), caps, 0.08, visual, r)


OBJECT_SPECS = {"valve": _valve(), "tpipe": _tpipe(), "football": _football()}


def _f(v) -> str:
    return " ".join(f"{x:.5g}" for x in v)


def _finger_xml(name: str) -> str:
    bx, by = FINGER_BASE[name]
    rng = THUMB_RANGE if name == "thumb" else JOINT_RANGE
    quat = "0 0 0 1" if name == "thumb" else "1 0 0 0"  # thumb turned 180 deg about z
    parts = [
        f'<body name="{name}_base" pos="{bx} {by} {-PALM_FACE + 0.002}" quat="{quat}" '
        f'gravcomp="1">',
        f'<joint name="{name}_abd" axis="0 0 1" range="{_f(rng[0])}"/>',
        f'<geom name="{name}_knuckle" type="sphere" size="0.012" mass="0.02" contype="0" '
        f'conaffinity="0" group="1" material="hand"/>',
    ]
    closing = ["</body>"]
    for i, (length, rad, mass) in enumerate(zip(LINK_LEN, LINK_R, LINK_MASS)):
        pos = "0 0 0" if i == 0 else f"{LINK_LEN[i - 1]} 0 0"
        tip = (
            f'<geom name="{name}_tip" type="sphere" size="{rad}" pos="{length} 0 0" '
            f'contype="0" conaffinity="0" group="3" mass="0"/>'
            if i == 2
            else ""
        )
        parts.append(
            f'<body name="{name}_l{i}" pos="{pos}" gravcomp="1">'
            f'<joint name="{name}_flex{i}" axis="0 1 0" range="{_f(rng[i + 1])}"/>'
            f'<geom name="{name}_link{i}" type="capsule" fromto="0 0 0 {length} 0 0" '
            f'size="{rad}" mass="{mass}" material="hand"/>{tip}'
        )
        closing.append("</body>")
    return "".join(parts) + "".join(closing)


def build_xml(object_name: str, timestep: float = 0.01, iterations: int = 3,
              ls_iterations: int = 3, max_contacts: int = MAX_CONTACTS) -> str:
    """MJCF text of the scene holding one object (see module docstring for the frames).

    `max_contacts` > 0 caps the contacts MJX hands to the solver (its `max_contact_points`
    numeric: the most-penetrating ones are kept); 0 keeps every candidate slot. C MuJoCo
    ignores it (it only ever creates active contacts)."""
    if object_name not in OBJECT_SPECS:
        raise ValueError(f"object={object_name!r}; allowed: {', '.join(OBJECTS)}")
    obj = OBJECT_SPECS[object_name]
    fingers = "".join(_finger_xml(n) for n in FINGER_NAMES)
    hx, hy, hz = PALM_HALF
    palm_caps = "".join(
        f'<geom name="palm_c{i}" type="capsule" size="{PALM_CAPSULE_R}" '
        f'fromto="{-hx + 0.008} {y} {-PALM_FACE + PALM_CAPSULE_R - (0.004 if y else 0.0)} '
        f'{hx - 0.008} {y} {-PALM_FACE + PALM_CAPSULE_R - (0.004 if y else 0.0)}" '
        f'mass="0.05" group="3"/>'
        for i, y in enumerate(PALM_CAPSULE_Y)
    )
    # Objects with a visual shell (the football's ellipsoid) hide their collision capsules
    # in group 3, which cameras do not see.
    cap_group = 3 if obj.visual and obj.name == "football" else 0
    obj_caps = "".join(
        f'<geom name="{obj.name}_c{i}" type="capsule" fromto="{_f(ft)}" size="{r}" '
        f'mass="{obj.mass / len(obj.capsules):.4f}" contype="1" conaffinity="6" '
        f'group="{cap_group}" material="{obj.name}" condim="3" '
        f'friction="{OBJECT_FRICTION} 0.01 0.001"/>'
        for i, (ft, r) in enumerate(obj.capsules)
    )
    finger_acts, wrist_acts = [], []
    for n in FINGER_NAMES:
        rng = THUMB_RANGE if n == "thumb" else JOINT_RANGE
        joints = [f"{n}_abd"] + [f"{n}_flex{i}" for i in range(3)]
        kp, fr = (THUMB_KP, THUMB_FORCE) if n == "thumb" else (FINGER_KP, FINGER_FORCE)
        for j, r in zip(joints, rng):
            finger_acts.append(
                f'<position name="{j}" joint="{j}" kp="{kp}" ctrlrange="{_f(r)}" '
                f'forcerange="{-fr} {fr}"/>'
            )
    for j, r, kp, fr in zip(("wrist_x", "wrist_y", "wrist_z", "wrist_roll"), WRIST_RANGE,
                            WRIST_KP, WRIST_FORCE):
        wrist_acts.append(
            f'<position name="{j}" joint="{j}" kp="{kp}" ctrlrange="{_f(r)}" '
            f'forcerange="{-fr} {fr}"/>'
        )
    wd = WRIST_KV_DAMPING
    tip_pairs = "".join(
        f'<pair geom1="{n}_tip" geom2="table" condim="3" '
        f'friction="{TIP_TABLE_FRICTION} {TIP_TABLE_FRICTION} 0.005 0.001 0.001"/>'
        for n in FINGER_NAMES)
    custom = (f'<custom><numeric name="max_contact_points" data="{int(max_contacts)}"/></custom>'
              if max_contacts > 0 else "")
    return f"""<mujoco model="reboot_hand_{obj.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" iterations="{iterations}" ls_iterations="{ls_iterations}"
          solver="Newton" cone="pyramidal" integrator="Euler"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <joint damping="{FINGER_DAMPING}" armature="{FINGER_ARMATURE}"/>
    <geom contype="2" conaffinity="1" condim="3" friction="1.0 0.01 0.001"
          solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </default>
  <asset>
    <material name="hand" rgba="0.75 0.75 0.78 1"/>
    <material name="palm" rgba="0.25 0.25 0.28 1"/>
    <material name="table" rgba="0.62 0.47 0.32 1"/>
    <material name="wall" rgba="0.85 0.85 0.80 1"/>
    <material name="{obj.name}" rgba="{_f(obj.rgba)}"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.2 1.2" dir="-0.25 0.15 -1" directional="true"
           diffuse="0.8 0.8 0.8" ambient="0.3 0.3 0.3"/>
    <geom name="table" type="plane" size="0.6 0.6 0.02" material="table" contype="4"
          conaffinity="1"/>
    <geom name="wall" type="box" size="0.01 0.6 0.4" pos="0.62 0 0.4" material="wall"
          contype="0" conaffinity="0" group="1"/>
    <camera name="overhead" pos="0 0 0.75" xyaxes="0 -1 0 1 0 0" fovy="45"/>
    <body name="wrist_base" pos="0 0 0" gravcomp="1">
      <joint name="wrist_x" type="slide" axis="1 0 0" range="{_f(WRIST_RANGE[0])}"
             damping="{wd[0]}" armature="0"/>
      <geom name="wrist_xm" type="sphere" size="0.001" mass="0.5" contype="0" conaffinity="0"
            group="4"/>
      <body name="wrist_y" gravcomp="1">
        <joint name="wrist_y" type="slide" axis="0 1 0" range="{_f(WRIST_RANGE[1])}"
               damping="{wd[1]}" armature="0"/>
        <geom name="wrist_ym" type="sphere" size="0.001" mass="0.5" contype="0"
              conaffinity="0" group="4"/>
        <body name="wrist_z" gravcomp="1">
          <joint name="wrist_z" type="slide" axis="0 0 1" range="{_f(WRIST_RANGE[2])}"
                 damping="{wd[2]}" armature="0"/>
          <geom name="wrist_zm" type="sphere" size="0.001" mass="0.5" contype="0"
                conaffinity="0" group="4"/>
          <body name="palm" gravcomp="1">
            <joint name="wrist_roll" type="hinge" axis="1 0 0" range="{_f(WRIST_RANGE[3])}"
                   damping="{wd[3]}" armature="0.01"/>
            <geom name="palm_plate" type="box" size="{hx} {hy} {hz}" material="palm"
                  contype="0" conaffinity="0" mass="0.3" group="1"/>
            <geom name="forearm" type="capsule" fromto="{-hx - 0.01} 0 0.02 {-hx - 0.13} 0 0.07"
                  size="0.025" material="palm" contype="0" conaffinity="0" mass="0"
                  group="1"/>
            {palm_caps}
            <!-- in the heel of the palm, tilted 40 deg toward the fingers, so an object
                 resting on the palm is in view rather than pressed on the lens -->
            <camera name="palm" pos="-0.04 0 {-PALM_FACE - 0.002}"
                    xyaxes="0 -1 0 0.766 0 0.643" fovy="90"/>
            <site name="palm_center" pos="0 0 {-PALM_FACE}" size="0.005"/>
            {fingers}
          </body>
        </body>
      </body>
    </body>
    <body name="object" pos="0 0 {obj.rest_height}">
      <joint name="object" type="free" damping="{OBJECT_DAMPING}" armature="0"/>
      {obj_caps}
      {obj.visual}
    </body>
  </worldbody>
  <contact>
    {tip_pairs}
  </contact>
  {custom}
  <actuator>
    {''.join(wrist_acts)}
    {''.join(finger_acts)}
  </actuator>
</mujoco>
"""


@functools.lru_cache(maxsize=None)
def _cached_xml(object_name: str, timestep: float, iterations: int, ls_iterations: int,
                max_contacts: int) -> str:
    return build_xml(object_name, timestep, iterations, ls_iterations, max_contacts)


def load_model(object_name: str, timestep: float = 0.01, iterations: int = 3,
               ls_iterations: int = 3, max_contacts: int = MAX_CONTACTS) -> mujoco.MjModel:
    """A fresh MjModel (callers may edit it) for one object."""
    return mujoco.MjModel.from_xml_string(
        _cached_xml(object_name, timestep, iterations, ls_iterations, max_contacts))
