"""The hand/arm env: Brax `Env` interface over MJX, unbatched and vmappable.

One class serves every task; the task's kind selects reset, action mapping, reward and
success. `state.pipeline_state` is the `mjx.Data`; `env.mj_model` / `env.mjx_model` give the
physics models. A NaN in the physics never leaves `step`: that env is reset in place,
`done` is raised and `metrics["nan_reset"]` counts it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs import batching, render, render_warp, rewards, scene
from envs.config import EnvConfig
from envs.tasks import Task


# Pick-up episodes start with the hand open above the table (abduction, MCP, PIP, DIP).
PICKUP_START_FINGERS = (0.0, 0.3, 0.2, 0.1)
PICKUP_START_WRIST = (0.0, 0.0, 0.2)
CAMERAS = ("overhead", "palm")


def _quat_mul(a, b):
    w1, x1, y1, z1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], -1)


def _yaw_quat(yaw):
    return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)], -1)


class HandEnv(Env):
    """REBOOT hand/arm scene for one task. Build through `envs.make`."""

    def __init__(self, task: Task, config: EnvConfig):
        self.task = task
        self.config = config
        self._mj_model = scene.load_model(task.object, config.timestep,
                                          config.solver_iterations, config.ls_iterations,
                                          config.max_contacts)
        self._mjx_model = mjx.put_model(self._mj_model)
        m = self._mj_model
        d0 = mujoco.MjData(m)
        mujoco.mj_forward(m, d0)
        self._data0 = mjx.put_data(m, d0)
        jid = lambda n: m.jnt_qposadr[m.joint(n).id]
        self._wrist_q = np.array([jid(n) for n in ("wrist_x", "wrist_y", "wrist_z",
                                                    "wrist_roll")])
        finger_joints = [f"{f}_{j}" for f in scene.FINGER_NAMES
                         for j in ("abd", "flex0", "flex1", "flex2")]
        self._finger_q = np.array([jid(n) for n in finger_joints])
        self._finger_u = np.array([m.actuator(n).id for n in finger_joints])
        self._wrist_u = np.array([m.actuator(n).id for n in ("wrist_x", "wrist_y", "wrist_z",
                                                             "wrist_roll")])
        self._obj_q = jid("object")
        self._obj_v = m.jnt_dofadr[m.joint("object").id]
        self._obj_body = m.body("object").id
        self._palm_body = m.body("palm").id
        self._palm_site = m.site("palm_center").id
        self._finger_lo = m.actuator_ctrlrange[self._finger_u, 0]
        self._finger_hi = m.actuator_ctrlrange[self._finger_u, 1]
        self._wrist_lo = m.actuator_ctrlrange[self._wrist_u, 0]
        self._wrist_hi = m.actuator_ctrlrange[self._wrist_u, 1]
        self._rest_height = scene.OBJECT_SPECS[task.object].rest_height
        self._neutral = np.array(list(scene.NEUTRAL_FINGERS) * 3 + list(scene.NEUTRAL_THUMB))
        self._open = np.array(list(PICKUP_START_FINGERS) * 4)
        self._scales = rewards.scales(task, config.reward_scales)
        self._warp = None
        if config.pixels and config.renderer == "warp":
            s = config.image_size
            self._warp = render_warp.make_warp_cameras(m, config.render_batch, s, s, CAMERAS)
        self._obs_size = len(self._finger_q) + 5 + task.action_size + (
            10 if config.privileged else 0)
        # Each jitted program that calls reset/step (a training iteration, an evaluation,
        # goal collection, a reset program) would otherwise trace the MJX step and the
        # cameras anew, seconds a time; through one jit per env the traced step is reused
        # (XLA inlines the call, so the compiled programs are unchanged).
        self._jit_reset = jax.jit(self._reset)
        self._jit_step = jax.jit(self._step)

    # --- Brax Env interface -------------------------------------------------------------
    @property
    def observation_size(self):
        size = {"state": (self._obs_size,)}
        if self.config.pixels:
            s = self.config.image_size
            size.update({cam: (s, s, 3) for cam in CAMERAS})
        return size

    @property
    def action_size(self) -> int:
        return self.task.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    @property
    def warp_cameras(self):
        """renderer='warp': the Warp camera function (`render_warp.make_warp_cameras`) the
        observations use; None otherwise."""
        return self._warp

    @property
    def dt(self) -> float:
        return self.config.ctrl_dt

    @property
    def episode_length(self) -> int:
        return self.config.episode_length

    def reset(self, rng: jax.Array) -> State:
        return self._jit_reset(rng)

    def step(self, state: State, action: jax.Array) -> State:
        return self._jit_step(state, action)

    def _reset(self, rng: jax.Array) -> State:
        data, info, metrics = self._fresh(rng)
        obs = self._obs(data, info["prev_action"])
        # per env under a vmap over keys, constants (zero velocities, reward, t) included,
        # so scans over steps trace their body once (envs.batching.per_lane)
        return batching.per_lane(State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info),
                                 rng)

    def state_from_data(self, data: mjx.Data, rng: jax.Array) -> State:
        """A fresh episode of this env starting from `data`, any physics state of the same
        model (e.g. what a pick-up env of this object left after a learned reset), instead of
        `_initial_data`: t = 0, prev_action zeros, metrics/obs as `reset` would give them.

        In-hand tasks never command the wrist, so its targets are set to the in-hand pose
        (0, 0, palm_height, pi) here; otherwise the wrist would keep whatever targets the
        source env left. Kinematics are recomputed so obs and metrics describe `data.qpos`
        (after `mjx.step`, positions lag qpos by one integration step). `rng` becomes
        `info["rng"]`, the key of this env's own NaN restarts."""
        if data.qpos.shape != self._data0.qpos.shape or data.ctrl.shape != self._data0.ctrl.shape:
            raise ValueError(f"data of another model: qpos {data.qpos.shape}, ctrl "
                             f"{data.ctrl.shape}; this env has {self._data0.qpos.shape}, "
                             f"{self._data0.ctrl.shape}")
        if self.task.kind == "inhand":
            pose = jnp.array([0.0, 0.0, self.config.palm_height, math.pi], data.ctrl.dtype)
            data = data.replace(ctrl=data.ctrl.at[self._wrist_u].set(pose))
        data = mjx.kinematics(self._mjx_model, data)
        data = mjx.com_pos(self._mjx_model, data)
        data = mjx.camlight(self._mjx_model, data)
        action = jnp.zeros(self.action_size)
        meas = self._measure(data)
        info = {"rng": rng, "t": jnp.zeros((), jnp.int32), "prev_action": action,
                **rewards.initial_info(self.task, meas)}
        metrics = {**rewards.initial_metrics(self.task, self._scales, meas),
                   "nan_reset": jnp.zeros(())}
        obs = self._obs(data, action)
        return batching.per_lane(State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info),
                                 rng)

    def _step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -1.0, 1.0)
        data = state.pipeline_state
        data = data.replace(ctrl=self._ctrl(data.ctrl, action))

        def substep(d, _):
            return mjx.step(self._mjx_model, d), None

        data, _ = jax.lax.scan(substep, data, None, length=self.config.substeps)
        reward, done, metrics, new_info = self.score(data, state.info)
        info = {**state.info, **new_info, "t": state.info["t"] + 1, "prev_action": action}
        metrics = {**metrics, "nan_reset": jnp.zeros(())}

        # A NaN never leaves step: that env restarts in place (as reset would) and is done.
        bad = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))
        f_data, f_info, f_metrics = self._fresh(state.info["rng"])
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(bad, x, y), a, b)
        data = pick(f_data, data)
        # Only the env's own info keys restart; wrappers' keys (Brax's steps, truncation,
        # episode metrics) pass through so their trees keep their structure.
        info = {**info, **pick(f_info, {k: info[k] for k in f_info})}
        # wrappers' metric keys (Brax's EvalWrapper adds "reward") pass through too
        metrics = {**state.metrics, **pick(f_metrics, metrics)}
        metrics["nan_reset"] = bad.astype(jnp.float32)
        obs = self._obs(data, info["prev_action"])  # rendered once, from the chosen data
        reward = jnp.where(bad | ~jnp.isfinite(reward), 0.0, reward)
        done = jnp.where(bad, 1.0, done)
        return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done,
                             metrics=metrics, info=info)

    def score(self, data: mjx.Data, info: dict):
        """-> (reward, done, metrics, info updates) of the physics state `data` reached by a
        step of an episode whose info was `info`: what `step` computes from its physics
        (before a NaN restart). `data` needs its kinematics (positions, frames); planners
        and checks that run the physics elsewhere (C MuJoCo) score states with it."""
        return rewards.evaluate(self.task, self._scales, self._measure(data), info)

    def object_state(self, data: mjx.Data) -> jax.Array:
        """(5,) float32: the object's orientation (wxyz) and whether it rests in the palm
        (`rewards.at_rest_in_palm`, 1/0): what an in-hand reward of any pose needs of a
        state (`rewards.inhand_reward`). Replay stores it beside each transition, so prior
        rows of the same object get the new task's ground-truth reward."""
        meas = self._measure(data)
        return jnp.concatenate([meas["obj_quat"], rewards.at_rest_in_palm(meas)[None]]
                               ).astype(jnp.float32)

    def command(self, ctrl: jax.Array, action: jax.Array) -> jax.Array:
        """The actuator targets `step` applies for `action` from targets `ctrl`."""
        return self._ctrl(ctrl, jnp.clip(action, -1.0, 1.0))

    def _fresh(self, rng: jax.Array):
        """-> (data, info, metrics) of a new episode; `info["rng"]` is the next reset's."""
        rng, key = jax.random.split(rng)
        data = self._initial_data(key)
        action = jnp.zeros(self.action_size)
        meas = self._measure(data)
        info = {"rng": rng, "t": jnp.zeros((), jnp.int32), "prev_action": action,
                **rewards.initial_info(self.task, meas)}
        metrics = {**rewards.initial_metrics(self.task, self._scales, meas),
                   "nan_reset": jnp.zeros(())}
        return data, info, metrics

    # --- pieces ---------------------------------------------------------------------------
    def _ctrl(self, ctrl: jax.Array, action: jax.Array) -> jax.Array:
        fingers = action[-16:]
        if self.config.action_mode == "delta":
            finger_ctrl = jnp.clip(ctrl[self._finger_u] + fingers * self.config.delta_scale,
                                   self._finger_lo, self._finger_hi)
        else:
            finger_ctrl = self._finger_lo + (fingers + 1.0) * 0.5 * (self._finger_hi -
                                                                     self._finger_lo)
        ctrl = ctrl.at[self._finger_u].set(finger_ctrl)
        if self.task.kind != "inhand":
            wrist = ctrl[self._wrist_u[:3]] + action[:3] * self.config.wrist_step
            wrist = jnp.clip(wrist, self._wrist_lo[:3], self._wrist_hi[:3])
            ctrl = ctrl.at[self._wrist_u[:3]].set(wrist)
        return ctrl

    def robot_spec(self) -> dict:
        """What a real robot must match to run this env's policies: joint order and ranges,
        the layout of the `state` observation, cameras, the action's meaning and the control
        rate. Plain data (JSON-ready), the single source export's manifest copies."""
        m, c = self._mj_model, self.config
        fingers = [m.joint(int(m.actuator(int(u)).trnid[0])).name for u in self._finger_u]
        wrist = [m.joint(int(m.actuator(int(u)).trnid[0])).name for u in self._wrist_u]
        A = self.action_size
        layout = [["finger_qpos", 16], ["wrist_pos", 3], ["wrist_roll_sin_cos", 2],
                  ["finger_targets_normalized" if c.action_mode == "delta" and A == 16
                   else "previous_action", A]]
        if c.action_mode == "delta" and A != 16:  # the name keeps the prefix BC views cut
            layout[-1] = ["previous_action_slot_wrist_and_finger_targets_normalized", A]
        if c.privileged:
            layout.append(["object_state", 10])
        rng = lambda names: [[float(v) for v in m.jnt_range[m.joint(n).id]] for n in names]
        return {
            "task": self.task.name, "kind": self.task.kind, "control_hz": 1.0 / c.ctrl_dt,
            "finger_joints": fingers, "finger_joint_range": rng(fingers),
            "finger_target_range": [[float(lo), float(hi)] for lo, hi in
                                    zip(self._finger_lo, self._finger_hi)],
            "wrist_joints": wrist, "wrist_target_range": [[float(lo), float(hi)] for lo, hi in
                                                          zip(self._wrist_lo, self._wrist_hi)],
            "state_layout": layout, "state_size": int(self._obs_size),
            "cameras": list(CAMERAS) if c.pixels else [],
            "image_size": int(c.image_size) if c.pixels else None,
            "privileged": bool(c.privileged),
            "action": {"size": A, "range": [-1.0, 1.0], "mode": c.action_mode,
                       "delta_scale": float(c.delta_scale),
                       "wrist_step": float(c.wrist_step) if A != 16 else None,
                       "finger_slice": [A - 16, A]},
        }

    def finger_action(self, targets) -> jax.Array:
        """Finger joint targets (rad, 16) -> the [-1, 1] action entries that command them."""
        return 2.0 * (jnp.asarray(targets) - self._finger_lo) / (
            self._finger_hi - self._finger_lo) - 1.0

    def wrist_action(self, targets) -> jax.Array:
        """Wrist x, y, z targets (m, 3) -> [-1, 1] over their ranges (the observation's view;
        the action moves them by at most `wrist_step` a step)."""
        lo, hi = self._wrist_lo[:3], self._wrist_hi[:3]
        return 2.0 * (jnp.asarray(targets) - lo) / (hi - lo) - 1.0

    def hold_action(self) -> np.ndarray:
        """The action that keeps the episode's start pose: in-hand, the neutral cup the
        fingers start near (action_mode "delta": the start targets themselves, the zero
        action); pick-up and reposition, the wrist still and the fingers open."""
        if self.config.action_mode == "delta":
            fingers = np.zeros(16, np.float32)
        else:
            fingers = np.asarray(self.finger_action(
                self._neutral if self.task.kind == "inhand" else self._open), np.float32)
        return fingers if self.task.kind == "inhand" else np.concatenate(
            [np.zeros(3, np.float32), fingers])

    def _initial_data(self, key: jax.Array) -> mjx.Data:
        m, cfg = self._mj_model, self.config
        k_yaw, k_xy, k_flip, k_f = jax.random.split(key, 4)
        yaw = jax.random.uniform(k_yaw, (), minval=0.0, maxval=2 * math.pi)
        qpos = jnp.asarray(m.qpos0, dtype=jnp.float32)
        if self.task.kind == "inhand":
            wrist = jnp.array([0.0, 0.0, cfg.palm_height, math.pi])
            fingers = jnp.asarray(self._neutral) + jax.random.uniform(
                k_f, (16,), minval=-cfg.finger_noise, maxval=cfg.finger_noise)
            fingers = jnp.clip(fingers, self._finger_lo, self._finger_hi)
            xy = jax.random.uniform(k_xy, (2,), minval=-cfg.reset_offset,
                                    maxval=cfg.reset_offset)
            z = cfg.palm_height + scene.PALM_FACE + self._rest_height + 0.002
            quat = _yaw_quat(yaw)
        else:
            wrist = jnp.array([*PICKUP_START_WRIST, 0.0])
            fingers = jnp.asarray(self._open, dtype=jnp.float32)
            xy = jax.random.uniform(k_xy, (2,), minval=-cfg.table_extent,
                                    maxval=cfg.table_extent)
            z = self._rest_height + 0.001
            flip = jax.random.bernoulli(k_flip).astype(jnp.float32) * math.pi
            flip_q = jnp.stack([jnp.cos(flip / 2), jnp.sin(flip / 2), 0.0 * flip, 0.0 * flip])
            quat = _quat_mul(_yaw_quat(yaw), flip_q)
        qpos = qpos.at[self._wrist_q].set(wrist).at[self._finger_q].set(fingers)
        pos = jnp.concatenate([xy, jnp.full((1,), z, dtype=jnp.float32)])
        qpos = qpos.at[self._obj_q:self._obj_q + 3].set(pos)
        qpos = qpos.at[self._obj_q + 3:self._obj_q + 7].set(quat)
        ctrl = jnp.zeros(m.nu).at[self._wrist_u].set(wrist).at[self._finger_u].set(fingers)
        # Kinematics only: enough for observations and success; the first `mjx.step` runs
        # the full forward pass anyway, and skipping it here halves the compile time.
        data = self._data0.replace(qpos=qpos, ctrl=ctrl)
        data = mjx.kinematics(self._mjx_model, data)
        data = mjx.com_pos(self._mjx_model, data)
        return mjx.camlight(self._mjx_model, data)  # camera poses, for rendering

    def _measure(self, data: mjx.Data) -> dict:
        """Quantities the reward, success and observation need, named once."""
        palm_rot = data.xmat[self._palm_body]
        palm_c = data.site_xpos[self._palm_site]
        obj_pos = data.xpos[self._obj_body]
        obj_com = data.xipos[self._obj_body]
        rel = palm_rot.T @ (obj_com - palm_c)
        return {
            "obj_pos": obj_pos,
            "obj_com": obj_com,
            "obj_quat": data.xquat[self._obj_body],
            "obj_vel": data.qvel[self._obj_v:self._obj_v + 3],
            "palm_center": palm_c,
            "palm_normal": -palm_rot[:, 2],  # outward normal of the palm face (world)
            "obj_in_palm_frame": jnp.array([rel[0], rel[1], -rel[2]]),  # z = height over face
            "rest_height": self._rest_height,
        }

    def _obs(self, data: mjx.Data, action: jax.Array) -> dict:
        roll = data.qpos[self._wrist_q[3]]
        if self.config.action_mode == "delta":  # the targets the next delta moves
            action = action.at[-16:].set(self.finger_action(data.ctrl[self._finger_u]))
            if self.action_size != 16:  # the wrist's too: blocked by the table or the
                # object, its target runs ahead of its position and the servo presses with
                # kp x the gap (WRIST_FORCE, 100 N, at 1.25 cm), unseen without it
                action = action.at[:3].set(self.wrist_action(data.ctrl[self._wrist_u[:3]]))
        parts = [data.qpos[self._finger_q], data.qpos[self._wrist_q[:3]],
                 jnp.stack([jnp.sin(roll), jnp.cos(roll)]), action]
        if self.config.privileged:
            palm_c = data.site_xpos[self._palm_site]
            parts += [data.xipos[self._obj_body] - palm_c, data.xquat[self._obj_body],
                      data.qvel[self._obj_v:self._obj_v + 3]]
        obs = {"state": jnp.concatenate(parts).astype(jnp.float32)}
        if self._warp is not None:  # set only with pixels and renderer="warp"
            obs.update({cam: out[0] for cam, out in self._warp(data).items()})
        elif self.config.pixels:
            s = self.config.image_size
            for cam in CAMERAS:
                obs[cam] = render.render_camera(self._mjx_model, data, cam, s, s,
                                                method=self.config.render_method)[0]
        return obs

