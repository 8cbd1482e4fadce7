"""`reboot actor`: the robot side of `reboot train --robot`. It runs the deploy loop
(runner.py: the same deadlines, watchdog, clamps, e-stop and logs) with the learner's live
policy, and sends every finished episode to the learner (link.py).

* Parameters: a link thread asks the learner for newer ones every `poll_s`; the policy call
  of the next control step takes them (a reference swap: the exported program reads its
  parameters as an argument, so nothing compiles and no deadline moves).
* Exploration: the first `warmup_episodes` (the learner's start_steps) act uniformly at
  random, then the policy samples (the deterministic action is for deploy).
* With the learned reset, each whole pick-up goes with its episode as a BC demo
  (reset_demos.py), which the learner keeps for the next BC training.
* Episodes go out from an outbox the actor keeps until the learner reports them in a
  checkpoint; when the learner stops answering for `learner_timeout_s`, the actor finishes
  the episode it is in, starts no other (the robot holds its last targets), and sends the
  outbox again once a learner answers, from where that learner's checkpoint ends.
* A restarted actor asks the learner where it is and continues the episode count.

This side imports jax (to call the exported programs), numpy and ZeroMQ, never MJX.
"""

from __future__ import annotations

import dataclasses
import pathlib
import secrets
import threading
import time

import numpy as np

from harness.robot import artifacts, camera, link, protocol, reset_demos, runner, to_buffer


@dataclasses.dataclass(frozen=True)
class ActorConfig:
    poll_s: float = 0.5  # how often the link thread asks for newer parameters
    learner_timeout_s: float = 5.0  # silence after which the actor holds between episodes
    hello_timeout_s: float = 600.0  # how long to wait for a learner at the start
    # episodes run but not yet learnt from beyond which no new one starts: the robot's
    # data stays near the learner's policy, and the outbox stays small
    max_ahead: int = 4

    def __post_init__(self):
        for name in ("poll_s", "learner_timeout_s", "hello_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r}: allowed a number > 0")
        if not (isinstance(self.max_ahead, int) and self.max_ahead >= 1):
            raise ValueError(f"max_ahead={self.max_ahead!r}: allowed an int >= 1")


class LivePolicy:
    """The live policy and classifier of a learner's ART_DIR, with the newest parameters
    the link thread has put in its slot (taken at the next call)."""

    def __init__(self, arts: artifacts.Artifacts, seed: int):
        import jax

        self.arts, self._jax = arts, jax
        self._pending = None
        self.version = self.offered = None
        m = arts.manifest["artifacts"]
        self._like = {n: self._tree(arts, n, m[n]["params"]) for n in ("policy", "classifier")
                      if n in m}
        self.params = dict(self._like)
        self.random = True  # warm-up: uniform random actions
        self._rng = np.random.default_rng(seed)
        self._key = jax.random.PRNGKey(seed)
        self.action_size = int(arts.manifest["robot"]["action"]["size"])

    def _tree(self, arts, name, leaves):
        """Zeros in the tree of the program's params argument (its exported in_tree)."""
        exp = getattr(arts, name).exported
        args_def = exp.in_tree.children()[0]  # (params, obs)
        zeros = [np.zeros(e["shape"], e["dtype"]) for e in leaves]
        return self._jax.tree.unflatten(args_def.children()[0], zeros)

    def offer(self, params: dict):
        """Wire parameters (link thread) -> the slot; checked against the program's."""
        new = {}
        for name, like in self._like.items():
            view = like["view"] if name == "policy" else like
            got = [link.array_from_wire(x) for x in params[name]]
            want = self._jax.tree.leaves(view)
            if [(g.shape, g.dtype) for g in got] != [(w.shape, w.dtype) for w in want]:
                raise protocol.ProtocolError(f"{name} parameters do not match the live "
                                             "program's (another run's learner?)")
            tree = self._jax.tree.unflatten(self._jax.tree.structure(view), got)
            new[name] = {**like, "view": tree} if name == "policy" else tree
        self._pending = (params["version"], new)
        self.offered = params["version"]  # what the link asks past (taken or not yet)

    def warm_up(self):
        """Call each live program once on zeros: its first call compiles (seconds),
        outside any deadline."""
        ins = self.arts.manifest["artifacts"]
        zeros = lambda name: {k: np.zeros([1] + v["shape"], v["dtype"])
                              for k, v in ins[name]["inputs"].items()}
        p = {**self.params["policy"], "key": np.asarray(self._key), "greedy": np.zeros((), bool)}
        self.arts.policy(p, zeros("policy"))
        if "classifier" in self.params:
            self.arts.classifier(self.params["classifier"], zeros("classifier"))

    def _take(self):
        pending, self._pending = self._pending, None
        if pending is not None:
            self.version, fresh = pending
            self.params.update(fresh)

    def policy(self, obs: dict):
        self._take()
        n = next(iter(obs.values())).shape[0]
        if self.random or self.version is None:
            return self._rng.uniform(-1.0, 1.0, (n, self.action_size)).astype(np.float32)
        self._key, k = self._jax.random.split(self._key)
        p = {**self.params["policy"], "key": np.asarray(k), "greedy": np.zeros((), bool)}
        return self.arts.policy(p, obs)

    def classifier(self, frames: dict):
        self._take()
        return self.arts.classifier(self.params["classifier"], frames)


class Actor:
    def __init__(self, learner: str, robot: str, log_dir, cfg: runner.RunnerConfig,
                 acfg: ActorConfig = ActorConfig(), log=print, name: str | None = None,
                 camera_pairs=()):
        """`camera_pairs`: NAME=SOURCE cameras read on this machine (deploy --camera)."""
        self.say, self.acfg = log, acfg
        self.log_dir = pathlib.Path(log_dir)
        self.name = name or f"actor-{secrets.token_hex(3)}"
        self.link = protocol.Client(learner, timeout_s=acfg.learner_timeout_s)
        hello = self._hello(learner)
        art = self.log_dir / "live"
        art.mkdir(parents=True, exist_ok=True)
        for fname, data in hello["art"].items():
            (art / pathlib.Path(fname).name).write_bytes(data)
        arts = artifacts.load(art)
        if "params" not in arts.manifest["artifacts"]["policy"]:
            raise artifacts.ArtifactError(f"{learner}: its policy is not a live one (the "
                                          "learner of `reboot train --robot` serves those)")
        self.live = LivePolicy(arts, seed=int(hello["episodes"]))
        self.live.offer(hello["params"])
        self.live.warm_up()
        self.session = hello["session"]
        self.warmup = int(hello["warmup_episodes"])
        self.index = max(int(hello["episodes"]), len(list(self.log_dir.glob("episode-*.mcap"))))
        self.seq = int(hello["next_seq"])
        self.received = self.learned = self.seq - 1
        self.done = bool(hello["done"])
        self.cams = list(arts.manifest["robot"]["cameras"])
        live = artifacts.Artifacts(arts.manifest, self.live.policy,
                                   self.live.classifier if arts.classifier else None,
                                   arts.resets)
        steps = cfg.episode_steps or int(hello["episode_steps"])
        self.runner = runner.Runner(live, protocol.Client(robot),
                                    dataclasses.replace(cfg, episode_steps=steps),
                                    self.log_dir, log=log,
                                    cameras=camera.parse_sources(camera_pairs, self.cams))
        self.outbox: list[dict] = []
        self.lock = threading.Lock()
        self.heard = time.monotonic()
        self.fatal = None  # set by the link thread when it cannot go on
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._link_loop, daemon=True)
        self._thread.start()

    def _hello(self, learner: str) -> dict:
        deadline = time.monotonic() + self.acfg.hello_timeout_s
        while True:
            got = self.link.request("hello", timeout_s=min(10.0, self.acfg.hello_timeout_s),
                                    actor=self.name)
            if got is not None and got.get("ok"):
                return got
            if got is not None:
                raise ConnectionError(f"{learner}: hello refused: {got.get('error')}")
            if time.monotonic() > deadline:
                raise ConnectionError(f"{learner}: no learner answered in "
                                      f"{self.acfg.hello_timeout_s:.0f} s (is `reboot train "
                                      "--robot` running there?)")

    # --- the link thread ------------------------------------------------------------------
    def _link_loop(self):
        try:
            self._link()
        except Exception as e:  # noqa: BLE001 - the control loop stops on it, in one line
            self.fatal = f"the link to the learner failed: {type(e).__name__}: {e}"

    def _link(self):
        last_poll = 0.0
        while not self._stop.is_set():
            with self.lock:
                todo = next((m for m in self.outbox if m["seq"] > self.received), None)
            if todo is not None:
                got = self.link.request("episode", **todo)
                if got is None:
                    continue
                self.heard = time.monotonic()
                if not got.get("ok"):
                    self.say(f"actor: the learner refused episode {todo['seq']}: "
                             f"{got.get('error')}")
                    time.sleep(1.0)
                    continue
                if int(got["received"]) < todo["seq"] - 1:
                    self.say(f"actor: the learner has episodes up to {got['received']}; "
                             "sending from there")
                self._acknowledged(got)
            elif time.monotonic() - last_poll > self.acfg.poll_s:
                last_poll = time.monotonic()
                have = -1 if self.live.offered is None else self.live.offered
                got = self.link.request("params", have=have, session=self.session)
                if got is not None and got.get("ok"):
                    self.heard = time.monotonic()
                    self.session = got.get("session", self.session)
                    if "params" in got:
                        self.live.offer(got["params"])
                    self._acknowledged(got)
            else:
                time.sleep(0.02)

    def _acknowledged(self, got: dict):
        with self.lock:
            # a restarted learner reports its checkpoint's seq: the rest goes again
            self.received, self.learned = int(got["received"]), int(got["learned"])
            self.outbox = [m for m in self.outbox if m["seq"] > int(got["durable"])]
            self.done = self.done or bool(got.get("done"))

    # --- episodes -------------------------------------------------------------------------
    def learner_silent(self) -> bool:
        return time.monotonic() - self.heard > self.acfg.learner_timeout_s

    def waiting(self) -> int:
        """Episodes the learner has not taken yet."""
        with self.lock:
            return sum(m["seq"] > self.received for m in self.outbox)

    def ahead(self) -> int:
        """Episodes run that the learner has not learnt from yet."""
        with self.lock:
            return self.seq - 1 - self.learned

    def run(self, max_episodes: int | None = None, reset: str | None = None) -> int:
        """Episodes until the learner is done (or `max_episodes`); -> episodes run."""
        ran, holding = 0, False
        while not self.done and not self.runner.stopped and (max_episodes is None
                                                             or ran < max_episodes):
            if self.fatal:
                raise ConnectionError(self.fatal)
            if self.learner_silent():
                if not holding:
                    self.say(f"actor: the learner is silent; holding the hand, "
                             f"{len(self.outbox)} episode(s) kept to send")
                    holding = True
                time.sleep(0.1)
                continue
            if holding:
                self.say("actor: the learner answers again; resuming")
                holding = False
            if self.ahead() >= self.acfg.max_ahead:  # the learner is behind: let it catch up
                time.sleep(0.05)
                continue
            self.live.random = self.index < self.warmup
            t0 = time.monotonic()
            s = self.runner.episode(self.index, seed=self.index, reset=reset)
            wall = time.monotonic() - t0
            ep = to_buffer.read_episode(pathlib.Path(s["log"]))
            stretches = to_buffer.episode_stretches(s["log"], self.cams, ep)
            demo = reset_demos.episode_demo(ep, self.live.arts.manifest)  # a learned reset's
            summary = {k: s[k] for k in ("steps", "reward", "classifier_success")}
            msg = {"seq": self.seq, "index": self.index, "summary": {
                **summary, "wall_s": wall, "params_version": self.live.version,
                "random": self.live.random, "events": s["events"]},
                "stretches": [link.tree_to_wire(x) for x in stretches],
                "reset_demo": None if demo is None else {
                    **link.tree_to_wire(demo), "success_from": "sim" if ep.lifted else "none"}}
            with self.lock:
                self.outbox.append(msg)
            how = "random" if self.live.random else f"policy v{self.live.version}"
            self.say(f"actor: episode {self.index} ({how}): {s['steps']} steps, classifier "
                     f"reward {summary['reward']}, overruns {s['events']['overrun']}")
            self.seq += 1
            self.index += 1
            ran += 1
        return ran

    def flush(self, timeout_s: float = 30.0) -> bool:
        """Wait until the learner has taken every episode (or is done, wanting no more);
        -> whether nothing is left to send."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.done:
            if not self.waiting():
                return True
            time.sleep(0.05)
        return not self.waiting()

    def close(self):
        self._stop.set()
        self._thread.join(timeout=10)
