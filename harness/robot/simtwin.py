"""`reboot simtwin`: a robot in its own process, served over the wire protocol, so deploy,
logging and the safety paths run for real in tests and rehearsals.

It steps the task's MJCF with C MuJoCo (`mujoco.mj_step`) in real time (simulated time
follows the wall clock between requests), renders both cameras when asked (MuJoCo's
renderer where an OpenGL context exists, else the harness's pure-JAX renderer on the CPU),
and rehearses faults: reply latency, dropped camera frames (the last frame is sent again
with its old timestamp, as a stalled camera would), joint-reading noise. Unlike the runner,
the twin may use `envs`: it plays the world, so it reuses the env's scene and starts.
"""

from __future__ import annotations

import dataclasses
import socket
import subprocess
import sys
import threading
import time
import warnings

import numpy as np

from harness.robot import protocol

STARTS = ("palm", "table")  # what `reset` may ask for (PROTOCOL.md)


@dataclasses.dataclass(frozen=True)
class TwinConfig:
    task: str = "valve_pose_a"
    image_size: int = 64
    cameras: tuple = ("overhead", "palm")
    latency_ms: float = 0.0
    drop_frames: float = 0.0
    joint_noise: float = 0.0
    seed: int = 0

    def __post_init__(self):
        import envs
        if self.task not in envs.TASK_SPECS:
            raise ValueError(f"--task {self.task!r}: allowed {', '.join(envs.TASK_SPECS)}")
        for name, v, ok, allowed in (
                ("image-size", self.image_size, 32 <= self.image_size <= 256,
                 "32..256 (what an export can be)"),
                ("latency-ms", self.latency_ms, self.latency_ms >= 0, ">= 0"),
                ("drop-frames", self.drop_frames, 0 <= self.drop_frames <= 1, "0..1"),
                ("joint-noise", self.joint_noise, self.joint_noise >= 0, ">= 0 (rad)")):
            if not ok:
                raise ValueError(f"--{name} {v}: allowed {allowed}")


class Twin:
    """The simulated robot: state, physics clock and the protocol handler."""

    def __init__(self, cfg: TwinConfig):
        import jax
        import mujoco
        from mujoco import mjx

        import envs

        self.cfg = cfg
        self.env = envs.make(cfg.task, pixels=False)
        self.spec = self.env.robot_spec()
        self.spec.update(cameras=list(cfg.cameras), image_size=int(cfg.image_size))
        self.model = self.env.mj_model
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._finger_u = np.array([m.actuator(n).id for n in self.spec["finger_joints"]])
        self._finger_q = np.array([m.jnt_qposadr[m.joint(n).id]
                                   for n in self.spec["finger_joints"]])
        self._wrist_u = np.array([m.actuator(n).id for n in self.spec["wrist_joints"]])
        self._wrist_q = np.array([m.jnt_qposadr[m.joint(n).id]
                                  for n in self.spec["wrist_joints"]])
        self._lo = np.array([r[0] for r in self.spec["finger_target_range"]])
        self._hi = np.array([r[1] for r in self.spec["finger_target_range"]])
        self._object = m.body("object").id
        self._palm = m.site("palm_center").id
        self._wlo = np.array([r[0] for r in self.spec["wrist_target_range"]])
        self._whi = np.array([r[1] for r in self.spec["wrist_target_range"]])
        self._rng = np.random.default_rng(cfg.seed)
        # the two starts a `reset` asks for: the in-hand episode's (object in the palm) and
        # the pick-up task's (object on the table, hand open above it), the learned reset's
        obj = self.env.task.object
        pickup = envs.make(f"pickup_{obj}", pixels=False)
        self._reset_fns = {"palm": jax.jit(self.env.reset), "table": jax.jit(pickup.reset)}
        self._mjx, self._get_data = mjx, mjx.get_data
        self._render = None  # made on the camera thread: an OpenGL context is per thread
        self._frames: dict = {}
        self._lock = threading.Lock()
        self.stopped = False
        self.errors = 0
        self.reset(cfg.seed)

    def _make_renderer(self):
        import mujoco
        s = int(self.cfg.image_size)
        try:
            with warnings.catch_warnings():  # GLFW warns when there is no display
                warnings.simplefilter("ignore")
                gl = mujoco.Renderer(self.model, s, s)

            def render(camera, data):
                gl.update_scene(data, camera=camera)
                return gl.render()
            return render
        except Exception:  # noqa: BLE001 - no OpenGL context here: the pure-JAX renderer
            import jax
            from envs import render as jax_render
            mm = self.env.mjx_model
            method = self.env.config.render_method
            one = jax.jit(lambda d, cam: jax_render.render_camera(mm, d, cam, s, s,
                                                                  method=method)[0],
                          static_argnums=1)
            return lambda camera, data: np.asarray(one(self._mjx.put_data(self.model, data),
                                                       camera))

    # --- the world --------------------------------------------------------------------
    def reset(self, seed: int, start: str = "palm") -> None:
        import jax
        import mujoco
        if start not in STARTS:
            raise ValueError(f"start={start!r}: allowed {', '.join(STARTS)}")
        state = self._reset_fns[start](jax.random.PRNGKey(int(seed)))
        d = self._get_data(self.model, state.pipeline_state)
        with self._lock:
            self.data.qpos[:], self.data.qvel[:] = d.qpos, d.qvel
            self.data.ctrl[:] = d.ctrl
            self.data.time = 0.0
            mujoco.mj_forward(self.model, self.data)
            self._t0 = time.monotonic()
            self.stopped = False

    def advance(self, max_steps: int = 200) -> int:
        """Step physics until simulated time reaches the wall time since the reset."""
        import mujoco
        n = 0
        with self._lock:
            due = time.monotonic() - self._t0
            while self.data.time < due and n < max_steps:
                mujoco.mj_step(self.model, self.data)
                n += 1
        return n

    def capture(self) -> None:
        """One frame a camera of the current state, as a camera streams them: observe
        replies send the latest at once (a dropped frame keeps the last one and its old
        stamp). Runs on the camera thread; physics is only locked for the state copy."""
        import copy
        if self._render is None:
            self._render = self._make_renderer()
        with self._lock:
            snapshot = copy.copy(self.data)
        now = time.time_ns()
        for cam in self.cfg.cameras:
            if cam in self._frames and self._rng.random() < self.cfg.drop_frames:
                continue
            frame = protocol.frame_to_wire(self._render(cam, snapshot), now)
            with self._lock:
                self._frames[cam] = frame

    def frames(self) -> dict:
        with self._lock:
            return dict(self._frames)

    def camera_loop(self, hz: float, until) -> None:
        period = 1.0 / hz
        while not until():
            t = time.monotonic()
            self.capture()
            time.sleep(max(0.0, period - (time.monotonic() - t)))

    # --- the protocol -----------------------------------------------------------------
    def handle(self, msg: dict) -> dict:
        op = msg["op"]
        if self.cfg.latency_ms:
            time.sleep(self.cfg.latency_ms / 1000)
        if op == "reset":
            self.reset(int(msg.get("seed", 0)), str(msg.get("start", "palm")))
            return {}
        with self._lock:
            return self._handle(op, msg)

    def _handle(self, op: str, msg: dict) -> dict:
        if op == "hello":
            return {"robot": {k: self.spec[k] for k in ("finger_joints", "wrist_joints",
                                                         "cameras", "image_size",
                                                         "control_hz")}, "sim": True}
        if op == "stop":
            self.stopped = True  # targets stay where they are: the hand holds
            return {}
        if op == "observe":
            q = self.data.qpos[self._finger_q].copy()
            if self.cfg.joint_noise:
                q += self._rng.normal(0, self.cfg.joint_noise, q.shape)
            lo, hi = self._lo, self._hi
            return {"t_ns": time.time_ns(), "finger_qpos": q.tolist(),
                    "wrist_qpos": self.data.qpos[self._wrist_q].tolist(),
                    "finger_targets": self.data.ctrl[self._finger_u].tolist(),
                    "wrist_targets": self.data.ctrl[self._wrist_u].tolist(),
                    "frames": dict(self._frames) if msg.get("frames", True) else {},
                    "stopped": self.stopped, "target_range": [lo.tolist(), hi.tolist()],
                    "sim": {"lifted": self._lifted()}}
        if op == "command":
            if self.stopped:
                raise ValueError("stopped: commands are refused until a reset")
            t = np.asarray(msg["finger_targets"], np.float64)
            if t.shape != (16,) or not np.all(np.isfinite(t)):
                raise ValueError(f"finger_targets: need 16 finite numbers, got {t.shape}")
            self.data.ctrl[self._finger_u] = np.clip(t, self._lo, self._hi)
            if msg.get("wrist_targets") is not None:
                w = np.asarray(msg["wrist_targets"], np.float64)
                if w.shape != (4,) or not np.all(np.isfinite(w)):
                    raise ValueError(f"wrist_targets: need 4 finite numbers, got {w.shape}")
                self.data.ctrl[self._wrist_u] = np.clip(w, self._wlo, self._whi)
            return {}
        raise ValueError(f"op={op!r}: not handled")  # unreachable: unpack checked it

    def _lifted(self) -> bool:
        """The pick-up task's success (envs/rewards.py): the object's centre of mass high
        enough above the table and close to the palm centre; what a sim knows and a robot
        does not, so `reboot record` can label demos without an operator's key."""
        from envs.rewards import HOLD_DISTANCE, LIFT_HEIGHT
        com = self.data.xipos[self._object]
        near = np.linalg.norm(com - self.data.site_xpos[self._palm]) <= HOLD_DISTANCE
        return bool(com[2] >= LIFT_HEIGHT and near)


def serve(cfg: TwinConfig, address: str = "tcp://127.0.0.1:5555", log=print,
          until=None, camera_hz: float = 20.0) -> None:
    """Run the twin until `until()` is true (default: for ever); errors are replied, counted
    and logged, never raised."""
    import zmq

    twin = Twin(cfg)
    done = until or (lambda: False)
    threading.Thread(target=twin.camera_loop, args=(camera_hz, done), daemon=True).start()
    while len(twin.frames()) < len(cfg.cameras) and not done():
        time.sleep(0.05)  # the first frames compile the renderer: ready only after them
    sock = zmq.Context.instance().socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    sock.bind(address)

    def on_error(text):
        twin.errors += 1
        log(f"simtwin: rejected a request ({text})")
    log(f"simtwin ready on {address} ({cfg.task}, {cfg.image_size}px)")
    try:
        while not done():
            if not protocol.serve_once(sock, twin.handle, on_error):
                twin.advance()
                sock.poll(1, zmq.POLLIN)  # wait up to 1 ms for the next request
            else:
                twin.advance()
    finally:
        sock.close(linger=0)


REBOOT = [sys.executable, "-c", "import sys; from harness.cli import main; sys.exit(main())"]


def spawn(task: str = "valve_pose_a", image_size: int = 64,
          timeout_s: float = 240.0) -> tuple[subprocess.Popen, str]:
    """`reboot simtwin` in its own process on a free local port, returned once it says it is
    ready (its cameras compiled): -> (process, address). The caller terminates it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(REBOOT + ["simtwin", "--port", str(port), "--task", task,
                                      "--image-size", str(image_size)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + timeout_s
    for line in proc.stdout:
        if "simtwin ready" in line or time.monotonic() > deadline:
            break
    if proc.poll() is not None:
        raise RuntimeError(f"reboot simtwin exited with {proc.returncode} before it was ready")
    return proc, f"tcp://127.0.0.1:{port}"
