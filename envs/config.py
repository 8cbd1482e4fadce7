"""Flat, frozen env configuration; `envs.make(name, **overrides)` validates overrides here."""

from __future__ import annotations

import dataclasses
from typing import Any

from envs.scene import MAX_CONTACTS


RENDERERS = ("jax", "warp")
# How finger actions command the joints: "absolute" maps [-1, 1] onto each joint's range
# (a new target anywhere in the range every 0.1 s); "delta" moves each current target by at
# most delta_scale rad a step, clipped to the range, so the zero action holds the pose.
ACTION_MODES = ("absolute", "delta")
# nearest-hit searches of the pure-JAX renderer (`envs.render.render_camera(method=...)`)
RENDER_METHODS = ("reduce", "loop")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything static about one env. Changing a field means a new jit compile."""

    ctrl_dt: float = 0.1  # 10 Hz control, as on the robot
    timestep: float = 0.01  # physics step; substeps = ctrl_dt / timestep, scanned
    # Newton solver iterations: 3/3 keeps every physical acceptance (expert, palm rest,
    # no NaN) and is ~40% faster than 4/6 on the GPU (analysis/benchmarks).
    solver_iterations: int = 3
    ls_iterations: int = 3
    # Contacts handed to MJX's solver (most-penetrating first); 0 = every candidate slot.
    max_contacts: int = MAX_CONTACTS
    privileged: bool = False  # add the object pose to obs["state"]
    episode_length: int = 100  # control steps; enforced by wrappers / the training loop
    palm_height: float = 0.25  # palm origin height for in-hand tasks (palm up)
    reset_offset: float = 0.01  # in-hand: uniform xy offset of the object on the palm (m)
    finger_noise: float = 0.05  # in-hand: uniform noise on the initial finger targets (rad)
    table_extent: float = 0.12  # pick-up/reposition: object xy uniform in +-extent (m)
    wrist_step: float = 0.02  # pick-up: wrist target moves at most this per control step
    # finger actions (ACTION_MODES above). The paper says only "target positions at 10 Hz".
    # With "delta" the observation's action slot holds the current finger targets (in the
    # [-1, 1] units of "absolute"), not the last delta, so the state stays Markov.
    action_mode: str = "absolute"
    delta_scale: float = 0.1  # "delta": rad a finger target moves at most per control step
    reward_scales: tuple[tuple[str, float], ...] = ()  # overrides of the task's scales
    pixels: bool = False  # add obs["overhead"] and obs["palm"] (uint8 HxWx3); off = free
    image_size: int = 64  # square camera images, 32..256 pixels a side
    # "jax": the pure-JAX ray caster (default, any backend, vmappable over any batch);
    # "warp": MJX's Warp renderer (optional warp-lang; vmap over exactly render_batch envs)
    renderer: str = "jax"
    render_batch: int = 0  # envs the Warp render context is sized for (renderer="warp")
    # renderer="jax": "loop" (a loop over geoms carrying each ray's nearest hit; default:
    # 80.8K vs 53.0K env steps/s with two 64x64 cameras at 4,096 envs on an H200) or
    # "reduce" ((ray, geom) arrays reduced per geom type); same images, different kernels
    render_method: str = "loop"

    @property
    def substeps(self) -> int:
        return int(round(self.ctrl_dt / self.timestep))

    def validate(self) -> "EnvConfig":
        def need(ok: bool, field: str, allowed: str):
            if not ok:
                raise ValueError(f"{field}={getattr(self, field)!r}; allowed: {allowed}")

        need(self.timestep > 0 and abs(self.substeps * self.timestep - self.ctrl_dt) < 1e-9,
             "timestep", "a positive divisor of ctrl_dt (e.g. 0.01, 0.02, 0.025)")
        need(self.ctrl_dt > 0, "ctrl_dt", "> 0 seconds")
        need(1 <= self.solver_iterations <= 100, "solver_iterations", "1..100")
        need(1 <= self.ls_iterations <= 100, "ls_iterations", "1..100")
        need(isinstance(self.max_contacts, int) and 0 <= self.max_contacts <= 512,
             "max_contacts", "an integer 0..512 (0 = no cap)")
        need(self.episode_length >= 1, "episode_length", ">= 1 control steps")
        need(0.1 <= self.palm_height <= 0.4, "palm_height", "0.1..0.4 m")
        need(0 <= self.reset_offset <= 0.03, "reset_offset", "0..0.03 m")
        need(0 <= self.finger_noise <= 0.5, "finger_noise", "0..0.5 rad")
        need(0 <= self.table_extent <= 0.18, "table_extent", "0..0.18 m")
        need(0 < self.wrist_step <= 0.05, "wrist_step", "0..0.05 m")
        need(self.action_mode in ACTION_MODES, "action_mode", ", ".join(ACTION_MODES))
        need(isinstance(self.delta_scale, (int, float)) and 0 < self.delta_scale <= 0.5,
             "delta_scale", "0..0.5 rad (exclusive of 0)")
        need(isinstance(self.pixels, bool), "pixels", "True or False")
        need(isinstance(self.image_size, int) and 32 <= self.image_size <= 256, "image_size",
             "an integer 32..256")
        need(self.renderer in RENDERERS, "renderer", ", ".join(RENDERERS))
        need(self.render_method in RENDER_METHODS, "render_method", ", ".join(RENDER_METHODS))
        need(isinstance(self.render_batch, int) and self.render_batch >= 0 and (
            self.render_batch >= 1 or self.renderer != "warp" or not self.pixels),
             "render_batch", "an int >= 1 with renderer='warp' (the number of vmapped envs)")
        return self


FIELDS = tuple(f.name for f in dataclasses.fields(EnvConfig))


_DEFAULTS = EnvConfig()


def misfit(value, default, annotation: str = "") -> str | None:
    """What a field whose default is `default` allows, when `value` is not of that kind
    (a float field takes an int; a None default is an optional number, or an optional list
    where the field's `annotation` says tuple; a list field also takes a mapping; floats
    must be finite); None when it fits. Checked before any range check, which could otherwise
    trip over comparing, say, a string with a number."""
    import math

    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "true or false"
    if isinstance(default, int):
        return None if number and isinstance(value, int) else "an integer"
    if default is None and "tuple" in str(annotation):
        return None if value is None or isinstance(value, (list, tuple)) else "a list or null"
    if isinstance(default, float) or default is None:
        if (value is None and default is None) or (number and math.isfinite(value)):
            return None
        return "a finite number" + (" or null" if default is None else "")
    if isinstance(default, str):
        return None if isinstance(value, str) else "a string"
    if isinstance(default, tuple):
        return None if isinstance(value, (list, tuple, dict)) else "a list"
    return None


def make_config(**overrides: Any) -> EnvConfig:
    unknown = sorted(set(overrides) - set(FIELDS))
    if unknown:
        raise ValueError(f"unknown env override(s) {unknown}; allowed: {', '.join(FIELDS)}")
    for field, value in overrides.items():
        if field != "reward_scales" and (kind := misfit(value, getattr(_DEFAULTS, field))):
            raise ValueError(f"{field}={value!r}; allowed: {kind}")
    scales = overrides.get("reward_scales")
    if isinstance(scales, dict):
        scales = sorted(scales.items())
    if isinstance(scales, (list, tuple)):  # YAML / --set give lists: a config must hash
        if not all(isinstance(p, (list, tuple)) and len(p) == 2 for p in scales):
            raise ValueError(f"reward_scales={scales!r}; allowed: {{term: scale}} or "
                             "[[term, scale], ...]")
        overrides["reward_scales"] = tuple((str(k), float(v)) for k, v in scales)
    return EnvConfig(**overrides).validate()
