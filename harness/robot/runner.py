"""The 10 Hz robot loop: exported policy and classifier against a robot over the wire.

Each control step has an absolute deadline (start + k periods, so lateness never
accumulates). In a step: observe (joints and frames), build the observation exactly as the
manifest lays it out, run the policy, turn its action into finger targets and make them safe
(finite, inside the joint ranges, at most `max_step` rad from the last target), command,
score the frames with the classifier, log everything, sleep to the deadline. The watchdog:
when the link misses its reply, a frame is older than `frame_timeout_s` or the policy ends
past the deadline, the step holds the last safe target instead (an event on /safety), and
the next good step resumes from there. The e-stop (`estop()`, wired to SIGINT/SIGTERM by
`reboot deploy`) sends "stop" at once and commands nothing more.

An episode is a list of phases on one deadline grid: with the export's BC policies, the
learned reset (pick-up from a table start, the scripted roll) before the in-hand phase;
each phase is a controller (step, reply, frames) -> Command, and the watchdog, clamps,
e-stop and logging are the same in every phase. In-hand steps also log what the policy saw
and what was executed, which `reboot logs to-buffer` turns into prior data; pick-up steps
likewise (`/pickup`), which it turns into BC reset demos.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from typing import NamedTuple

import numpy as np

from harness.robot import protocol
from harness.robot.artifacts import ArtifactError, Artifacts, check_robot
from harness.robot.camera import preprocess
from harness.robot.log import EpisodeLog
from harness.robot.mapping import (executed_action, normalized, pickup_action, pickup_obs,
                                    roll_target, safe_targets, state_vector)

HOLD_EVENTS = ("link_stale", "camera_stale", "policy_overrun", "bad_reply")
RESETS = ("learned", "robot")
RESET_TIMEOUT_S = 30.0  # a reset may take a robot (or a person) a while
FRESH_FRAMES_TIMEOUT_S = 2.0  # from the reset's end to a frame of every camera after it


@dataclasses.dataclass(frozen=True)
class RunnerConfig:
    control_hz: float | None = None  # None: the manifest's (the rate the policy learnt at)
    max_step: float = 0.25  # rad a finger target may move in one step
    link_timeout_s: float | None = None  # None: 40% of a period
    frame_timeout_s: float = 0.35  # a frame older than this is stale
    episode_steps: int | None = None  # None: the manifest's episode length

    def __post_init__(self):
        for name, v in (("control_hz", self.control_hz), ("link_timeout_s", self.link_timeout_s),
                        ("episode_steps", self.episode_steps)):
            if v is not None and not v > 0:
                raise ValueError(f"{name}={v!r}: allowed a number > 0 (or unset)")
        if not (self.max_step > 0 and self.frame_timeout_s > 0):
            raise ValueError(f"max_step={self.max_step}, frame_timeout_s="
                             f"{self.frame_timeout_s}: allowed numbers > 0")


class Runner:
    def __init__(self, arts: Artifacts, client: protocol.Client, cfg: RunnerConfig,
                 log_dir, log=print, cameras: dict | None = None):
        """`cameras`: {name: VideoSource} read on this machine instead of the robot's frames
        (harness/robot/camera.py)."""
        self.arts, self.client, self.cfg, self.say = arts, client, cfg, log
        self.cameras = dict(cameras or {})
        self.log_dir = pathlib.Path(log_dir)
        m = arts.manifest
        self.spec = m["robot"]
        hello = client.request("hello", timeout_s=5.0)
        if hello is None or not hello["ok"]:
            raise ConnectionError(f"{client.address}: no hello reply in 5 s (is the robot or "
                                  "`reboot simtwin` serving there?)")
        check_robot(m, hello["robot"])
        self.hz = cfg.control_hz or self.spec["control_hz"]
        self.period = 1.0 / self.hz
        self.link_timeout = cfg.link_timeout_s or 0.4 * self.period
        self.steps = cfg.episode_steps or m["episode_length"]
        self.lo = np.array([r[0] for r in self.spec["finger_target_range"]])
        self.hi = np.array([r[1] for r in self.spec["finger_target_range"]])
        self.stopped = False
        self.pickup_spec = self.pickup_layout = None
        if arts.resets:
            self._check_reset(hello["robot"])
        self._warm_up()

    def _check_reset(self, robot: dict):
        """The learned reset's spec: in the manifest, matching the robot and the pick-up
        policies' inputs (a mismatch is one ArtifactError line before anything moves)."""
        m = self.arts.manifest
        if not m.get("reset") or not m.get("reset_robot"):
            raise ArtifactError("reset: the manifest has pick-up policies but no reset spec; "
                                "export again")
        check_robot(m, robot, key="reset_robot")
        self.pickup_spec = m["reset_robot"]
        # the BC policy's view drops the previous action (envs.demos.policy_obs)
        self.pickup_layout = [e for e in self.pickup_spec["state_layout"]
                              if not e[0].startswith("previous_action")]
        for name in self.arts.resets:
            ins = m["artifacts"][f"reset_{name}"]["inputs"]
            size = sum(n for _, n in self.pickup_layout)
            if ins["state"]["shape"] != [size]:
                raise ArtifactError(f"reset_{name}: reads a state of {ins['state']['shape']}, "
                                    f"the pick-up layout gives [{size}]")
            want = {"phase", "state", *self.pickup_spec["cameras"]}
            if set(ins) != want:
                raise ArtifactError(f"reset_{name}: reads {sorted(ins)}, the robot gives "
                                    f"{sorted(want)}")

    def _warm_up(self):
        """Run each network once on zeros: its first call compiles (seconds), outside any
        deadline."""
        ins = self.arts.manifest["artifacts"]
        zeros = lambda name: {k: np.zeros([1] + v["shape"], v["dtype"])
                              for k, v in ins[name]["inputs"].items()}
        self.arts.policy(zeros("policy"))
        if self.arts.classifier is not None:
            self.arts.classifier(zeros("classifier"))
        for name, policy in self.arts.resets.items():
            policy(zeros(f"reset_{name}"))

    def estop(self, *_):
        """Stop commanding now. Safe in a signal handler: it sets the flag the loop checks
        before every command and sends "stop" on a socket of its own (the loop's REQ socket
        may be mid-request)."""
        if not self.stopped:
            self.stopped = True
            stop = protocol.Client(self.client.address)
            stop.request("stop", timeout_s=0.5)
            stop.close()

    def _frames(self, reply, now_ns):
        """Each camera's frame (the robot's, or a local OpenCV source's), preprocessed as
        training sees frames; -> (frames, stale) with stale when one is missing or old."""
        s = self.spec["image_size"]
        out, stale = {}, False
        for cam in self.spec["cameras"]:
            if cam in self.cameras:
                got = self.cameras[cam].read()
                if got is None:
                    return None, True
                img, t_ns = got
            else:
                f = reply.get("frames", {}).get(cam)
                if f is None:
                    return None, True
                img, t_ns = protocol.frame_from_wire(f), int(f["t_ns"])
            out[cam] = preprocess(img, s)
            stale |= (now_ns - t_ns) > self.cfg.frame_timeout_s * 1e9
        return out, stale

    def episode(self, index: int, seed: int = 0, reset: str | None = None) -> dict:
        """One episode: the reset, then `steps` in-hand control steps. reset "robot": the
        robot's own start (the sim twin: the env's in-palm start); "learned" (the default
        when the export has pick-up policies): the REBOOT reset of appendix F, the object
        on the table, a BC pick-up policy, then the scripted roll to palm-up, the in-hand
        episode starting wherever the grasp left the object."""
        reset = reset or ("learned" if self.arts.resets else "robot")
        if reset not in RESETS:
            raise ValueError(f"reset={reset!r}: allowed {', '.join(RESETS)}")
        if reset == "learned" and not self.arts.resets:
            raise ValueError("reset='learned': this ART_DIR has no pick-up policies (export "
                             "a run trained with reset.oracle=false)")
        start = "table" if reset == "learned" else "palm"
        got = self.client.request("reset", timeout_s=RESET_TIMEOUT_S, seed=int(seed),
                                  start=start)
        if got is None or not got.get("ok"):
            why = f"no reply in {RESET_TIMEOUT_S:.0f} s" if got is None else got["error"]
            raise ConnectionError(f"{self.client.address}: reset (start={start}) failed: {why}")
        first = self.client.request("observe", timeout_s=2.0, frames=False)
        if first is None or not first.get("ok"):
            raise ConnectionError(f"{self.client.address}: no observation after the reset "
                                  f"({'no reply in 2 s' if first is None else first['error']})")
        await_frames_after(self.client, [c for c in self.spec["cameras"]
                                         if c not in self.cameras], first.get("t_ns"),
                           self.link_timeout)
        self._last_f = np.asarray(first["finger_targets"], np.float64)
        self._last_w = (np.asarray(first["wrist_targets"], np.float64)
                        if first.get("wrist_targets") is not None else None)
        path = self.log_dir / f"episode-{index:04d}.mcap"
        tally = _Tally()
        phases = [("inhand", self.steps, self._inhand_control(), True)]
        info = {"mode": reset}
        if reset == "learned":
            if self._last_w is None:
                raise ConnectionError(f"{self.client.address}: observe replies carry no "
                                      "wrist_targets, which the learned reset needs "
                                      "(PROTOCOL.md)")
            r = self.arts.manifest["reset"]
            which = "multi" if np.random.default_rng(seed).random() < r["p_multi"] else "single"
            info.update(policy=which, pickup_steps=r["pickup_steps"], roll_steps=r["roll_steps"])
            phases = [("pickup", r["pickup_steps"], self._pickup_control(which), False),
                      ("roll", r["roll_steps"], self._roll_control(), False)] + phases
        with EpisodeLog(path, metadata={"manifest": self.arts.manifest,
                                        "episode": {"index": index, "seed": seed,
                                                    "reset": info}}) as ep:
            self._t0, self._k = time.monotonic(), 0
            for name, n, control, score in phases:
                if not self._phase(ep, name, n, control, score, tally):
                    break
            else:
                self._last_look(ep, tally)
            if reset == "learned":
                info["wrist_targets_after_roll"] = (None if self._last_w is None
                                                    else self._last_w.tolist())
            summary = tally.summary(index, str(path), self.period, info)
            ep.record("/episode", time.time_ns(), summary)
        return summary

    # --- the three controllers: (phase step j, reply, frames) -> Command ---------------------
    def _inhand_control(self):
        a = self.spec["action"]

        def control(j, reply, frames):
            obs = {"state": self._inhand_state(reply)[None],
                   **{c: f[None] for c, f in frames.items()}}
            action = self.arts.policy(obs)[0]
            fingers, events = safe_targets(action, self._last_f, self.lo, self.hi, a["mode"],
                                           a["delta_scale"], self.cfg.max_step)
            return Command(fingers, None, events, True, obs["state"][0])
        return control

    def _inhand_state(self, reply) -> np.ndarray:
        """The in-hand policy's `state` from an observe reply and the last targets."""
        slot = normalized(self._last_f, self.lo, self.hi)
        return state_vector(self.spec["state_layout"], reply["finger_qpos"],
                            reply["wrist_qpos"], slot)

    def _last_look(self, ep, tally):
        """After the last command has had its period: one more observation, logged as the
        in-hand steps' are, with no command. It is the outcome frame of the episode's last
        transition (so an episode of n steps gives n transitions, as in simulation) and the
        classifier's reading of where the episode ended."""
        k = self._k
        if self.stopped:
            return
        event, reply, frames, now = self._observe()
        if event is not None:
            tally.count(event)
            ep.record("/safety", time.time_ns(), {"step": k, "phase": "final", "event": event})
            return
        ep.record("/obs", now, {"step": k, "state": self._inhand_state(reply)})
        for c, f in frames.items():
            ep.raw_image(c, now, f)
        self._log_look(ep, k, "final", now, reply, frames)
        self._score(ep, k, now, frames, tally)

    def _observe(self):
        """One observation: -> (its fault event or None, reply, frames, time in ns)."""
        reply = self.client.request("observe", timeout_s=self.link_timeout)
        now = time.time_ns()
        if reply is None or not reply.get("ok"):
            return ("link_stale" if reply is None else "bad_reply"), reply, None, now
        frames, stale = self._frames(reply, now)
        return ("camera_stale" if stale else None), reply, frames, now

    @staticmethod
    def _log_look(ep, k, phase, now, reply, frames):
        """A good observation's JPEG frames and joint readings (and the twin's state)."""
        for c, f in frames.items():
            ep.image(c, now, f)
        ep.record("/joints", now, {"step": k, "phase": phase,
                                   "finger_qpos": reply["finger_qpos"],
                                   "wrist_qpos": reply["wrist_qpos"],
                                   **({"sim": reply["sim"]} if "sim" in reply else {})})

    def _score(self, ep, k, now, frames, tally):
        """The classifier's reward and success of one step's frames, tallied and logged."""
        if self.arts.classifier is None:
            return
        out = self.arts.classifier({c: f[None] for c, f in frames.items()})
        r, logit = float(out["reward"][0]), float(out["logit"][0])
        tally.rewards.append(r)
        tally.successes.append(logit > 0)
        ep.record("/classifier", now, {"step": k, "logit": logit, "reward": r,
                                       "success": logit > 0})

    def _pickup_control(self, which: str):
        """The BC pick-up policy: its observation as `envs.demos.policy_obs` builds it (the
        pick-up state without the previous action, the phase clock), its first three
        entries move the wrist targets by up to `wrist_step` m, the rest the fingers."""
        spec, phase = self.pickup_spec, self.arts.manifest["reset"]["phase"]
        a = spec["action"]
        f0, f1 = a["finger_slice"]
        wlo = np.array([r[0] for r in spec["wrist_target_range"]])
        whi = np.array([r[1] for r in spec["wrist_target_range"]])
        flo = np.array([r[0] for r in spec["finger_target_range"]])
        fhi = np.array([r[1] for r in spec["finger_target_range"]])
        policy = self.arts.resets[which]

        def control(j, reply, frames):
            view = pickup_obs(self.pickup_layout, phase, j, reply, frames)
            action = np.asarray(policy({k: v[None] for k, v in view.items()})[0], np.float64)
            fingers, events = safe_targets(action[f0:f1], self._last_f, flo, fhi,
                                           a["mode"], a["delta_scale"], self.cfg.max_step)
            wrist = self._last_w.copy()
            move = action[:3]
            if np.all(np.isfinite(move)):
                wrist[:3] = np.clip(wrist[:3] + np.clip(move, -1, 1) * a["wrist_step"],
                                    wlo[:3], whi[:3])
            elif "nonfinite_action" not in events:
                events = events + ["nonfinite_action"]
            return Command(fingers, wrist, events, True,
                           pickup={"t": j, "state": view["state"], "phase": view["phase"]})
        return control

    def _roll_control(self):
        """The scripted roll (harness/loop/resets.py): fingers hold the grasp, the wrist targets
        move linearly to `wrist_goal` over `roll_moving_steps`, then hold there."""
        r = self.arts.manifest["reset"]
        goal, n = np.asarray(r["wrist_goal"], np.float64), int(r["roll_moving_steps"])

        def control(j, reply, frames):
            return Command(self._last_f, roll_target(self._last_w, goal, j, n), [], False)
        return control

    # --- one phase of control steps --------------------------------------------------------
    def _phase(self, ep, name, n, control, score, tally) -> bool:
        """`n` control steps of one phase on the episode's deadline grid; -> False once
        the e-stop came."""
        for j in range(n):
            k = self._k
            if self.stopped:
                tally.count("estop")
                ep.record("/safety", time.time_ns(), {"step": k, "phase": name,
                                                      "event": "estop"})
                return False
            start = time.monotonic()
            deadline = self._t0 + (k + 1) * self.period
            event, reply, frames, now = self._observe()
            cmd = Command(self._last_f, None if name == "inhand" else self._last_w, [], False)
            out, before, before_w = None, self._last_f, self._last_w
            if event is None:
                ti = time.monotonic()
                out = control(j, reply, frames)
                if out.inferred:
                    tally.infer_ms.append((time.monotonic() - ti) * 1e3)
                if time.monotonic() > deadline:
                    event = "policy_overrun"
                else:
                    cmd = out
            if self.stopped:
                continue  # the e-stop came during the step: nothing more goes out
            # the command goes out first; logging and the classifier come after it
            fields = {"finger_targets": cmd.fingers.tolist()}
            if cmd.wrist is not None:
                fields["wrist_targets"] = cmd.wrist.tolist()
            sent = self.client.request("command", timeout_s=self.link_timeout, **fields)
            delivered = sent is not None and bool(sent.get("ok"))
            if delivered:
                self._last_f = cmd.fingers
                if cmd.wrist is not None:
                    self._last_w = cmd.wrist
            ep.record("/command", time.time_ns(), {"step": k, "phase": name, **fields,
                                                   "hold": event is not None,
                                                   "delivered": delivered})
            for e in ([event] if event else []) + list(cmd.events):
                tally.count(e)
                ep.record("/safety", time.time_ns(), {"step": k, "phase": name, "event": e})
            if out is not None and out.state is not None:
                # what the policy saw, exactly (raw frames beside the JPEG ones), and what was
                # executed: `reboot logs to-buffer` turns these into replay transitions
                ep.record("/obs", now, {"step": k, "state": out.state})
                for c, f in frames.items():
                    ep.raw_image(c, now, f)
                if event is None and delivered:
                    ep.record("/transition", now, {"step": k, "action": executed_action(
                        cmd.fingers, before, self.lo, self.hi, self.spec["action"])})
            if out is not None and out.pickup is not None:
                # the BC policy's view and what was executed in its units: `reboot logs
                # to-buffer` turns whole pick-ups into BC reset demos
                for c, f in frames.items():
                    ep.raw_image(c, now, f)
                done = event is None and delivered
                ep.record("/pickup", now, {
                    "step": k, **out.pickup, "delivered": done,
                    "action": pickup_action(cmd.fingers, cmd.wrist, before, before_w,
                                            self.pickup_spec) if done else None})
            if event is None:
                self._log_look(ep, k, name, now, reply, frames)
                if score:
                    self._score(ep, k, now, frames, tally)
            # everything is logged before the wait: a chunk's compression after the
            # deadline would start the next step late
            late = time.monotonic() - deadline
            ep.record("/timing", time.time_ns(), {
                "step": k, "phase": name, "work_ms": (time.monotonic() - start) * 1e3,
                "late_ms": max(late, 0) * 1e3,
                # jitter: how late the step began after its scheduled start
                "start_late_ms": (start - (self._t0 + k * self.period)) * 1e3})
            if late > 0:
                tally.count("overrun")
            else:
                wait_until(deadline)
            tally.loop_ms.append((time.monotonic() - start) * 1e3)
            tally.steps[name] = tally.steps.get(name, 0) + 1
            self._k += 1
        return True


def await_frames_after(client, cameras, since_ns, link_timeout_s: float) -> None:
    """Poll until each of the robot's `cameras` sends a frame taken at or after `since_ns`
    (robot clock: the first observation after a reset). A frame from before the reset can
    still be young enough to pass the staleness check: the episode's first step would then
    act on (and log, as a demo's first image) the world the reset replaced; on a busy
    machine it can also be old enough to hold that step."""
    if not cameras or since_ns is None:
        return
    end = time.monotonic() + FRESH_FRAMES_TIMEOUT_S
    while True:
        reply = client.request("observe", timeout_s=link_timeout_s)
        frames = (reply or {}).get("frames") or {}
        if all(c in frames and int(frames[c]["t_ns"]) >= int(since_ns) for c in cameras):
            return
        if time.monotonic() > end:
            raise ConnectionError(f"{client.address}: no frame of every camera "
                                  f"({', '.join(cameras)}) taken after the reset in "
                                  f"{FRESH_FRAMES_TIMEOUT_S:.0f} s")
        time.sleep(0.005)


class Command(NamedTuple):
    fingers: np.ndarray  # 16 finger targets, rad
    wrist: np.ndarray | None  # 4 wrist targets (x, y, z m; roll rad), None: leave them
    events: list  # safety events of making the command safe
    inferred: bool  # a network ran (its time counts as inference)
    state: np.ndarray | None = None  # the in-hand policy's `state` input, for the log
    pickup: dict | None = None  # the pick-up policy's view {t, state, phase}, for the log


class _Tally:
    """An episode's counts and timings across its phases."""

    def __init__(self):
        self.events = {k: 0 for k in HOLD_EVENTS + ("nonfinite_action", "action_clipped",
                                                    "step_clamped", "overrun", "estop")}
        self.infer_ms, self.loop_ms, self.rewards, self.successes = [], [], [], []
        self.steps: dict = {}

    def count(self, event: str):
        self.events[event] += 1

    def summary(self, index: int, log: str, period: float, reset: dict) -> dict:
        return {"episode": index, "steps": self.steps.get("inhand", 0), "log": log,
                "reset": {**reset, "steps": {k: v for k, v in self.steps.items()
                                             if k != "inhand"}},
                "reward": float(np.sum(self.rewards)) if self.rewards else None,
                "classifier_success": bool(self.successes[-1]) if self.successes else None,
                "events": self.events,
                "inference_ms_p50": _pct(self.infer_ms, 50),
                "inference_ms_p99": _pct(self.infer_ms, 99),
                "loop_ms_p99": _pct(self.loop_ms, 99),
                "loop_ms_histogram": np.histogram(self.loop_ms, bins=np.arange(
                    0, 4 * period * 1e3 + 1, 5))[0].tolist() if self.loop_ms else []}


SPIN_S = 0.002  # the last stretch before a deadline is spun, not slept: a sleeping thread
# wakes up to milliseconds late on a busy machine (the 10 Hz jitter target is 2 ms p99)


def wait_until(deadline: float) -> None:
    """Sleep, then spin the last SPIN_S, until time.monotonic() reaches `deadline`."""
    rest = deadline - time.monotonic() - SPIN_S
    if rest > 0:
        time.sleep(rest)
    while time.monotonic() < deadline:
        pass


def _pct(xs, q):
    return float(np.percentile(xs, q)) if xs else None
