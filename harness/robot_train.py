"""`reboot train --robot`: the learner of robot training (the training side: the robot side,
harness/robot/, imports none of this). A robot's actor (harness/robot/actor.py) runs the
policy at the control rate and sends each finished episode here over the link
(harness/robot/link.py); the learner stores it in the online ring and runs the same updates as
simulated training, `Programs.learn` (one `agent_step` per stored transition, one classifier
step per episode), while the robot runs the next episode, then hands the actor new
parameters. Learning is one episode behind acting, as in any asynchronous actor-learner.

The RUN_DIR is a simulated run's (config.yaml, goals, ckpt/, results rows, the final buffers
and DONE), with one lane, so `reboot plot`, `reboot export` and `--prior` read robot runs
unchanged. A results row and a checkpoint follow every `eval_every` env steps of robot data;
a row's success and return are the classifier's (the robot has no ground truth):
`classifier_success` of the chunk's episodes and the mean sum of their rewards, and
`robot_hours` is the robot's wall-clock time, resets included. The checkpoint's last row
holds `seq`, the last episode it contains: a learner killed at any moment resumes from it,
and the actor, which keeps every episode until it is in a checkpoint, sends the rest again.
"""

from __future__ import annotations

import collections
import json
import pathlib
import secrets
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from harness import atomic, checkpoint, export, rundir, train as train_lib
from harness.config import TrainConfig
from harness.lanes import initial_carry, of as lanes_of
from harness.prior import OBJECT_FIELD, OBJECT_SIZE
from harness.robot import link, protocol, reset_demos
from harness.rundir import RunError, write_results

LIVE_DIR = "live"  # RUN_DIR/live: the ART_DIR the actor gets (parameters an argument)
LOG_DIR = "robot_logs"  # RUN_DIR/robot_logs: where a local actor writes its episode logs
DEMO_DIR = "reset_demos"  # RUN_DIR/reset_demos: each taken episode's pick-up, a BC demo


def check_config(cfg: TrainConfig) -> None:
    """What a robot run can be: one lane, pixels, classifier rewards (a robot reports no
    ground truth and no object pose), one env. One line per problem, before anything runs."""
    r = cfg.run
    for ok, field, value, allowed in (
            (r.reward == "vice", "run.reward", r.reward, "vice (a robot has no ground truth)"),
            (r.pixels, "run.pixels", r.pixels, "true (a robot's policy sees its cameras)"),
            (not cfg.env_config.privileged, "env.privileged", cfg.env_config.privileged,
             "false (a robot does not observe the object's pose)"),
            (r.seeds == 1 and not r.scratch_seeds and not r.lanes, "run.seeds", r.seeds,
             "1, without scratch seeds or lanes (one robot, one agent)"),
            (r.envs_per_seed == 1 and not r.auto_reset, "run.envs_per_seed", r.envs_per_seed,
             "1, without auto_reset (one robot)")):
        if not ok:
            raise RunError(f"--robot: {field}={value!r}; allowed {allowed}")


def _bind(address: str):
    """A REP socket bound at `address`; one RunError line when it cannot be."""
    import zmq
    if not address.startswith("tcp://"):
        raise RunError(f"--learner {address!r}: allowed tcp://HOST:PORT (the address the "
                       "learner listens on)")
    sock = zmq.Context.instance().socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    try:
        sock.bind(address)
    except zmq.ZMQError as e:
        sock.close(linger=0)
        raise RunError(f"--learner {address}: {e} (another learner there? choose another "
                       "port)") from None
    return sock


def keep_demo(out: pathlib.Path, seq: int, wire: dict) -> pathlib.Path:
    """An episode's pick-up (the actor's `reset_demo`) as RUN_DIR/reset_demos/episode-SEQ
    .npz; a seq sent again writes the same file."""
    demo = link.tree_from_wire({k: v for k, v in wire.items() if k != "success_from"})
    path = pathlib.Path(out) / DEMO_DIR / f"episode-{seq:06d}.npz"
    path.parent.mkdir(exist_ok=True)
    flat = {"actions": demo["actions"], "success": demo["success"],
            "success_from": np.asarray(wire.get("success_from", "none")),
            **{f"obs/{k}": v for k, v in demo["obs"].items()}}
    return atomic.replace_with(path, lambda tmp: np.savez_compressed(tmp, **flat))


def bundle_demos(out: pathlib.Path, upto: int, manifest: dict) -> pathlib.Path | None:
    """The kept pick-ups of episodes seq <= `upto` -> RUN_DIR/reset_demos.npz in envs.demos'
    format (what `reboot train --demos` reads); None when there are none."""
    paths = [p for p in sorted((pathlib.Path(out) / DEMO_DIR).glob("episode-*.npz"))
             if int(p.stem.split("-")[1]) <= upto]
    if not paths:
        return None
    good, sources = [], set()
    for p in paths:
        with np.load(p) as f:
            good.append({"obs": {k[4:]: f[k] for k in f.files if k.startswith("obs/")},
                         "actions": f["actions"], "success": f["success"]})
            sources.add(str(f["success_from"]))
    demos = reset_demos.bundle(good, manifest, "sim" if "sim" in sources else "none",
                               source="robot training")
    return reset_demos.save(pathlib.Path(out) / reset_demos.FILE, demos)


def block_of(stretch: dict, L: int, action_size: int) -> list[dict]:
    """A stretch of n transitions (obs [n + 1], action [n], reward [n]) -> blocks of L
    rows as `Programs.learn` reads them (`transition`'s layout, `valid`), its last stored
    row `last` (the stretch's final frame as its next_obs)."""
    obs, action = stretch["obs"], np.asarray(stretch["action"], np.float32)
    n = action.shape[0]
    if n < 1 or action.shape[1:] != (action_size,) or len(stretch["reward"]) != n:
        raise protocol.ProtocolError(f"a stretch of {n} actions of {action.shape[1:]} and "
                                     f"{len(stretch['reward'])} rewards; allowed n >= 1 "
                                     f"actions of ({action_size},), n rewards, n + 1 frames")
    out = []
    for lo in range(0, n, L):
        k = min(L, n - lo)
        pad = lambda x, m=k: np.concatenate([x, np.zeros((L - m,) + x.shape[1:], x.dtype)])
        out.append({
            "obs": {c: pad(np.asarray(v)[lo:lo + k]) for c, v in obs.items()},
            "next_obs": {c: pad(np.asarray(v)[lo + 1:lo + k + 1]) for c, v in obs.items()},
            "action": pad(action[lo:lo + k]),
            "reward": pad(np.asarray(stretch["reward"], np.float32)[lo:lo + k]),
            "terminal": np.zeros(L, bool),
            "last": pad(np.asarray([False] * (k - 1) + [lo + k == n])),
            OBJECT_FIELD: np.zeros((L, OBJECT_SIZE), np.float32),
            "valid": pad(np.ones(k, bool))})
    return out


def on_lane_axis(tree):
    """The learner's one lane, unvmapped, back on the lane axis the run directory keeps."""
    return jax.tree.map(lambda x: x[None], tree)


class Learner:
    """The learner's state and its link server (a thread: replies go out while an update
    runs). `run()` trains until `run.total_env_steps` of robot data, then saves the prior
    buffers and DONE."""

    def __init__(self, cfg: TrainConfig, out, bind: str, priors=(), init_transitions=None,
                 platforms=("cpu",), log=print):
        check_config(cfg)
        self.cfg, self.out, self.say = cfg, pathlib.Path(out), log
        self._sock = _bind(bind)  # before anything is built or written: a taken port fails
        try:
            self._setup(priors, init_transitions, platforms)
        except BaseException:
            self._sock.close(linger=0)
            raise
        self.bind, self._stop = bind, threading.Event()
        self._server = threading.Thread(target=self._serve, daemon=True)
        self._server.start()

    def _setup(self, priors, init_transitions, platforms):
        """The RUN_DIR (new or resumed), the programs, the prior data and the live ART_DIR."""
        cfg, log = self.cfg, self.say
        priors = [pathlib.Path(p) for p in priors]
        meta = {**rundir.meta(cfg, priors, init_transitions, None), "robot": True}
        resume = rundir.check(self.out, meta)
        if resume and (self.out / "DONE").exists():
            raise RunError(f"{self.out}: robot run {cfg.run_id} already finished")
        setup = train_lib.prepare(cfg, self.out, meta, resume, priors, init_transitions,
                                  log=log)
        r, self.c = cfg.run, setup.c
        programs = self.c.programs
        self.prior, self.goals, self.resets = setup.prior, setup.goals, setup.resets
        self.lanes = lanes_of(cfg, programs)
        self.arm = "prior" if priors else "scratch"
        like = initial_carry(self.c, cfg, self.lanes)
        self.rows, self.chunk = [], 0
        if resume and checkpoint.latest(self.out) is not None:
            chunk, carry, self.rows = checkpoint.restore(self.out, like)
            like = jax.tree.map(jnp.asarray, carry)
            self.chunk = chunk + 1
            log(f"{self.out}: resuming robot run {cfg.run_id} after chunk {chunk}")
        self.carry = jax.tree.map(lambda x: x[0], like)  # one lane, unvmapped
        self.learn = jax.jit(programs.learn, donate_argnums=0)
        self.L, self.A = r.episode_length, programs.env.action_size
        self.warmup = -(-r.start_steps // self.L)
        last = self.rows[-1] if self.rows else {}
        self.durable = int(last.get("seq", 0))
        self.received = self.learned = self.durable  # seqs queued, and learnt from
        self.hours = float(last.get("robot_hours", 0.0))
        self.wall0 = float(last.get("wall_s", 0.0))
        self.t0 = time.perf_counter()
        self.stored_episodes = int(last.get("episodes_received", 0))
        self.chunk_eps: list[dict] = []
        self.metrics: dict = {}
        self.queue: collections.deque = collections.deque()
        self.lock = threading.Lock()
        self.done = False
        self.version = 0
        self.session = secrets.token_hex(4)  # this process's: versions count within it
        self.art = self._write_live(platforms)
        self.params = self._params()

    # --- what the actor gets ------------------------------------------------------------
    def _write_live(self, platforms) -> dict:
        """RUN_DIR/live: the lane's live policy and classifier (export.live_networks) with
        the manifest a deploy export has; -> {file name: bytes} for `hello`."""
        at = self.carry
        run = rundir.Restored(self.cfg, self.c, self.lanes, self.chunk, on_lane_axis(at),
                              self.rows)
        nets = export.live_networks(self.c.programs, at.agent, at.vice)
        export.export_lane(run, 0, self.out / LIVE_DIR, platforms,
                           None if self.cfg.reset.oracle else
                           {k: self.resets[k] for k in ("multi", "single")},
                           log=lambda s: None, source=self.out.resolve(), nets=nets)
        return {p.name: p.read_bytes() for p in sorted((self.out / LIVE_DIR).iterdir())}

    def _params(self) -> dict:
        """The wire form of the current policy and classifier parameters."""
        view = self.c.programs.agent.actor_view(self.carry.agent)
        out = {"version": self.version, "policy": [link.array_to_wire(np.asarray(x))
                                                     for x in jax.tree.leaves(view)]}
        out["classifier"] = [link.array_to_wire(np.asarray(x))
                             for x in jax.tree.leaves(self.carry.vice.params)]
        return out

    # --- the link server ------------------------------------------------------------------
    def _serve(self):
        """The link server's thread: from here on the only user of the socket."""
        import zmq
        sock = self._sock
        while not self._stop.is_set():
            if not sock.poll(50, zmq.POLLIN):
                continue
            protocol.serve_once(sock, self._handle, ops=link.OPS)
        sock.close(linger=0)

    def _handle(self, msg: dict) -> dict:
        with self.lock:
            if msg["op"] == "hello":
                self.say(f"actor {msg.get('actor', '?')} connected; next episode "
                         f"{self.received} (seq {self.received + 1})")
                return {"art": self.art, "params": self.params, "episodes": self.received,
                        "next_seq": self.received + 1, "warmup_episodes": self.warmup,
                        "episode_steps": self.L, "done": self.done, "session": self.session}
            if msg["op"] == "params":
                # another session's version numbers (a restarted learner's) do not compare
                newer = (msg.get("session") != self.session
                         or self.version > int(msg.get("have", -1)))
                return {**self._progress(), **({"params": self.params} if newer else {})}
            seq = int(msg["seq"])
            # a seq past received + 1 is not stored: the reply's `received` tells the actor
            # where to go on from (a restarted learner's checkpoint)
            if seq == self.received + 1 and not self.done:
                blocks = [b for s in msg["stretches"]
                          for b in block_of(link.tree_from_wire(s), self.L, self.A)]
                summary = {**dict(msg.get("summary") or {}), "index": msg.get("index")}
                if msg.get("reset_demo"):
                    keep_demo(self.out, seq, msg["reset_demo"])
                self.queue.append((seq, blocks, summary))
                self.received = seq
            return self._progress()

    def _progress(self) -> dict:
        """Where the learner is, in every `episode` and `params` reply."""
        return {"received": self.received, "durable": self.durable, "learned": self.learned,
                "version": self.version, "session": self.session, "done": self.done}

    # --- the training loop --------------------------------------------------------------
    def run(self, stop=lambda: False, idle_log_s: float = 30.0) -> list[dict]:
        """Train on what arrives until run.total_env_steps (or `stop()`); -> rows."""
        r = self.cfg.run
        self.say(f"learner listening on {self.bind}; {r.total_env_steps:,} env steps of robot "
                 f"data to learn from, {self.warmup} warm-up episode(s) of random actions "
                 "(the first update compiles: minutes on a CPU)")
        quiet = time.monotonic()
        while not stop() and int(self.carry.env_steps) < r.total_env_steps:
            with self.lock:
                item = self.queue.popleft() if self.queue else None
            if item is None:
                if time.monotonic() - quiet > idle_log_s:
                    self.say("learner: waiting for the actor's next episode ...")
                    quiet = time.monotonic()
                time.sleep(0.02)
                continue
            quiet = time.monotonic()
            self._learn_episode(*item)
        if int(self.carry.env_steps) >= r.total_env_steps:
            self._finish()
        return self.rows

    def _learn_episode(self, seq: int, blocks: list, summary: dict):
        learn = jnp.asarray(self.stored_episodes >= self.warmup)
        for block in blocks:
            self.carry, m = self.learn(self.carry, self.prior, self.goals, block, learn)
            self.metrics = m
        self.stored_episodes += 1
        self.learned = seq
        self.hours += float(summary.get("wall_s", 0.0)) / 3600.0
        self.chunk_eps.append(summary)
        self.version += 1
        params = self._params()
        with self.lock:
            self.params = params
        steps = int(self.carry.env_steps)
        self.say(f"episode {seq}: {summary.get('steps', '?')} steps, classifier reward "
                 f"{summary.get('reward')}, success {summary.get('classifier_success')}; "
                 f"{steps:,} env steps stored, params v{self.version}")
        mark = (self.chunk + 1) * self.cfg.run.eval_every
        if steps >= mark or steps >= self.cfg.run.total_env_steps:
            self._checkpoint(seq)

    def _checkpoint(self, seq: int):
        eps = self.chunk_eps
        ok = [e for e in eps if e.get("classifier_success") is not None]
        rew = [e["reward"] for e in eps if e.get("reward") is not None]
        m = jax.tree.map(np.asarray, self.metrics)
        self.rows.append({
            "run_id": self.cfg.run_id, "seed": int(self.lanes.seeds[0]), "arm": self.arm,
            "lane": "", "chunk": self.chunk, "env_step": int(self.carry.env_steps),
            "robot_hours": self.hours,
            "success": float(np.mean([e["classifier_success"] for e in ok])) if ok else None,
            "return": float(np.mean(rew)) if rew else None, "success_source": "classifier",
            "vice_accuracy": float(m["vice_accuracy"]) if "vice_accuracy" in m else None,
            "episodes": int(self.carry.episodes), "episodes_received": self.stored_episodes,
            "seq": seq, "params_version": self.version,
            # the actor's episode numbers (its log files) this row's chunk learnt from
            "episode_indices": [e.get("index") for e in eps],
            "wall_s": self.wall0 + time.perf_counter() - self.t0})
        write_results(self.out, self.rows)
        checkpoint.save(self.out, self.chunk, on_lane_axis(self.carry),
                        self.rows)
        with self.lock:
            self.durable = seq
        self.say(f"checkpoint {self.chunk}: {self.rows[-1]['env_step']:,} env steps, "
                 f"classifier success {self.rows[-1]['success']}, episodes up to {seq} durable")
        self.chunk += 1
        self.chunk_eps = []

    def _finish(self):
        demos = bundle_demos(self.out, self.learned, json.loads(self.art["manifest.json"]))
        if demos is not None:
            self.say(f"{demos}: the robot's pick-ups as BC reset demos (reboot train --demos)")
        train_lib.finish(self.cfg, self.c, on_lane_axis(self.carry), self.out)
        with self.lock:
            self.done = True
        self.say(f"{self.out}: robot run {self.cfg.run_id} finished "
                 f"({int(self.carry.env_steps):,} env steps, buffers saved, DONE)")

    def close(self, linger_s: float = 0.0):
        """Stop serving (after `linger_s`, so the actor hears `done`)."""
        time.sleep(linger_s)
        self._stop.set()
        self._server.join(timeout=5)


ACTORS = ("local", "remote")


def train_robot(cfg: TrainConfig, out, robot: str, bind: str, actor: str = "local",
                priors=(), init_transitions=None, log=print, stop=lambda: False,
                actor_args=()) -> list[dict]:
    """`reboot train --robot`: the learner here; with `actor` "local", `reboot actor` in a
    process of its own on this machine (its logs in RUN_DIR/robot_logs), else an actor
    started where the robot is (`reboot actor --learner ...`). -> results rows."""
    import subprocess

    from harness.robot.simtwin import REBOOT

    if actor not in ACTORS:
        raise ValueError(f"--actor {actor!r}: allowed {', '.join(ACTORS)}")
    log(f"learner: preparing {out} (goal images, the programs, the live policy's export: "
        "minutes on a CPU) ...")
    learner = Learner(cfg, out, bind, priors, init_transitions, log=log)
    proc = None
    if actor == "local":
        connect = bind.replace("tcp://*", "tcp://127.0.0.1").replace("0.0.0.0", "127.0.0.1")
        proc = subprocess.Popen(REBOOT + ["actor", "--learner", connect, "--robot", robot,
                                          "--log", str(learner.out / LOG_DIR), *actor_args])
    else:
        log(f"start the actor where the robot is: reboot actor --learner {bind} --robot "
            f"{robot} --log LOG_DIR")
    try:
        rows = learner.run(stop=lambda: stop() or (proc is not None and proc.poll()
                                                    is not None and not learner.queue))
    finally:
        learner.close(linger_s=2.0 if learner.done else 0.0)
        if proc is not None:
            try:
                proc.wait(timeout=60 if learner.done else 0.1)
            except subprocess.TimeoutExpired:
                proc.terminate()
                proc.wait(timeout=30)
    if proc is not None and not learner.done:
        raise RunError(f"the local actor exited with code {proc.returncode} before the run "
                       f"finished ({int(learner.carry.env_steps):,} of "
                       f"{cfg.run.total_env_steps:,} env steps; its message is above); the "
                       "checkpoint stays, run the same command to resume")
    return rows
