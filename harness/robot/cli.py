"""`reboot simtwin | deploy | actor | logs`: the robot side's commands, parsed here so that running
them imports neither MJX nor the env (`reboot --help` lists them through `add_parsers`)."""

from __future__ import annotations

import json
import pathlib
import signal
import sys

from harness.cli_parser import Parser

COMMANDS = ("simtwin", "deploy", "actor", "logs")


def add_parsers(sub) -> None:
    """The robot commands' subparsers (also listed by `reboot --help`)."""
    st = sub.add_parser("simtwin", help="a simulated robot served over the wire protocol (C "
                                        "MuJoCo in real time, both cameras, faults)")
    st.add_argument("--port", type=int, default=5555, help="TCP port (default: 5555)")
    st.add_argument("--bind", default="127.0.0.1",
                    help="address to listen on (default: 127.0.0.1, this machine only)")
    st.add_argument("--task", default="valve_pose_a", help="task scene (default: valve_pose_a)")
    st.add_argument("--image-size", type=int, default=64,
                    help="camera frames, pixels a side (default: 64)")
    st.add_argument("--latency-ms", type=float, default=0.0,
                    help="delay before every reply (default: 0)")
    st.add_argument("--drop-frames", type=float, default=0.0,
                    help="chance a frame is not refreshed (default: 0)")
    st.add_argument("--joint-noise", type=float, default=0.0,
                    help="std of the noise on joint readings, rad (default: 0)")
    st.add_argument("--seed", type=int, default=0, help="noise and start seed (default: 0)")

    dp = sub.add_parser("deploy", help="run exported artifacts on a robot at the control rate, "
                                       "one MCAP log per episode")
    dp.add_argument("art", type=pathlib.Path, help="ART_DIR written by `reboot export`")
    dp.add_argument("--robot", default="tcp://127.0.0.1:5555",
                    help="robot address (default: tcp://127.0.0.1:5555)")
    dp.add_argument("--episodes", type=int, default=1, help="episodes to run (default: 1)")
    dp.add_argument("--log", type=pathlib.Path, required=True, metavar="LOG_DIR",
                    help="where the episode logs go (required)")
    dp.add_argument("--steps", type=int, default=None,
                    help="control steps an episode (default: the run's episode length)")
    dp.add_argument("--max-step", type=float, default=0.25,
                    help="rad a finger target may move in one step (default: 0.25)")
    dp.add_argument("--camera", nargs="*", default=[], metavar="NAME=SOURCE",
                    help="read a camera on this machine with OpenCV instead of the robot's "
                         "frames: a device index or a video file, e.g. palm=0 (default: none)")
    dp.add_argument("--seed", type=int, default=0,
                    help="first episode's reset seed, +1 per episode (default: 0)")
    dp.add_argument("--reset", choices=["learned", "robot"], default=None,
                    help="how an episode starts: learned = the object on the table, the "
                         "exported BC pick-up and the roll to palm-up (the paper's reset); "
                         "robot = the robot's own in-hand start (default: learned when the "
                         "export has pick-up policies, else robot)")

    ac = sub.add_parser("actor", help="the robot side of `reboot train --robot`: runs the "
                                      "learner's live policy on a robot and sends it the "
                                      "episodes (start it where the robot is)")
    ac.add_argument("--learner", default="tcp://127.0.0.1:5556",
                    help="the learner's address (default: tcp://127.0.0.1:5556)")
    ac.add_argument("--robot", default="tcp://127.0.0.1:5555",
                    help="robot address (default: tcp://127.0.0.1:5555)")
    ac.add_argument("--log", type=pathlib.Path, required=True, metavar="LOG_DIR",
                    help="where the episode logs go (required; a restarted actor continues "
                         "the episode count there)")
    ac.add_argument("--episodes", type=int, default=None,
                    help="stop after this many episodes (default: until the learner is done)")
    ac.add_argument("--max-step", type=float, default=0.25,
                    help="rad a finger target may move in one step (default: 0.25)")
    ac.add_argument("--learner-timeout", type=float, default=5.0,
                    help="seconds of learner silence after which no new episode starts and "
                         "the hand holds (default: 5)")
    ac.add_argument("--wait", type=float, default=600.0,
                    help="seconds to wait for the learner at the start (default: 600)")
    ac.add_argument("--camera", nargs="*", default=[], metavar="NAME=SOURCE",
                    help="read a camera on this machine with OpenCV, as deploy --camera "
                         "(default: none)")
    ac.add_argument("--reset", choices=["learned", "robot"], default=None,
                    help="how an episode starts, as deploy --reset (default: learned when "
                         "the learner has pick-up policies, else robot)")

    lg = sub.add_parser("logs", help="robot episode logs: `recover FILE` salvages a file "
                                     "whose logger died; `to-buffer LOG_DIR --out DIR` makes "
                                     "them prior data for `reboot train --prior DIR`")
    lg.add_argument("action", choices=["recover", "to-buffer"],
                    help="recover: one .mcap file; to-buffer: a LOG_DIR of episodes")
    lg.add_argument("file", type=pathlib.Path, help="the .mcap file, or the LOG_DIR")
    lg.add_argument("--out", type=pathlib.Path, default=None,
                    help="to-buffer: the new prior-data folder (required); recover: the "
                         "salvaged file (default: FILE.recovered.mcap)")


def _fail(cmd: str, e: Exception) -> int:
    print(f"reboot {cmd}: {e}", file=sys.stderr)
    return 2


def main(argv: list[str]) -> int:
    p = Parser(prog="reboot")
    add_parsers(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(argv)
    if args.cmd == "simtwin":
        from harness.robot import simtwin
        if not 1 <= args.port <= 65535:
            return _fail("simtwin", ValueError(f"--port {args.port}: allowed 1..65535"))
        try:
            cfg = simtwin.TwinConfig(args.task, args.image_size, latency_ms=args.latency_ms,
                                     drop_frames=args.drop_frames, joint_noise=args.joint_noise,
                                     seed=args.seed)
        except ValueError as e:
            return _fail("simtwin", e)
        print("simtwin: building the scene and compiling the cameras (tens of seconds on a "
              "CPU) ...", flush=True)
        stop = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.append(1))
        simtwin.serve(cfg, f"tcp://{args.bind}:{args.port}",
                      log=lambda s: print(s, flush=True), until=lambda: bool(stop))
        return 0
    if args.cmd == "logs":
        from harness.robot import log, to_buffer
        try:
            if args.action == "to-buffer":
                if args.out is None:
                    raise ValueError("to-buffer: --out DIR is required (a new folder)")
                out, n = to_buffer.to_buffer(args.file, args.out)
                print(f"{args.file} -> {out}: {n} transitions (reboot train --prior {out})")
                rd = json.loads((out / "robot.json").read_text())["reset_demos"]
                if rd:
                    print(f"{args.file} -> {out / rd['file']}: {rd['demos']} pick-up demos, "
                          f"{rd['skipped']} incomplete left out (reboot train --demos "
                          f"{out / rd['file']})")
                return 0
            out, n = log.recover(args.file, args.out)
        except (OSError, ValueError) as e:
            return _fail("logs", e)
        print(f"{args.file} -> {out}: {n} messages salvaged")
        return 0
    if args.cmd == "actor":
        return _actor(args)
    return _deploy(args)


def _actor(args) -> int:
    from harness.robot import actor, artifacts, runner

    if args.episodes is not None and args.episodes < 1:
        return _fail("actor", ValueError(f"--episodes {args.episodes}: allowed an int >= 1"))
    try:
        cfg = runner.RunnerConfig(max_step=args.max_step)
        acfg = actor.ActorConfig(learner_timeout_s=args.learner_timeout,
                                 hello_timeout_s=args.wait)
        print(f"actor: waiting for the learner at {args.learner}, then a first inference "
              "(seconds) ...", flush=True)
        a = actor.Actor(args.learner, args.robot, args.log, cfg, acfg,
                        log=lambda s: print(s, flush=True), camera_pairs=args.camera)
    except (ValueError, ConnectionError, artifacts.ArtifactError) as e:
        return _fail("actor", e)
    for sig in (signal.SIGINT, signal.SIGTERM):  # the e-stop: no command after this
        signal.signal(sig, a.runner.estop)
    try:
        n = a.run(args.episodes, reset=args.reset)
    except (ConnectionError, ValueError) as e:  # the logs written so far stay
        return _fail("actor", e)
    a.flush()
    a.close()
    print(f"actor: {n} episode(s) run, {a.received} taken by the learner in all"
          + ("; the learner is done" if a.done else f", {a.waiting()} not sent"), flush=True)
    return 130 if a.runner.stopped else 0


def _deploy(args) -> int:
    from harness.robot import artifacts, camera, protocol, runner

    if args.episodes < 1:
        return _fail("deploy", ValueError(f"--episodes {args.episodes}: allowed an int >= 1"))
    try:
        cfg = runner.RunnerConfig(max_step=args.max_step, episode_steps=args.steps)
        arts = artifacts.load(args.art)
        client = protocol.Client(args.robot)
        print("deploy: loading the artifacts and a first inference (seconds) ...", flush=True)
        cams = camera.parse_sources(args.camera, arts.manifest["robot"]["cameras"])
        r = runner.Runner(arts, client, cfg, args.log, log=print, cameras=cams)
    except (ValueError, ConnectionError) as e:
        return _fail("deploy", e)
    for sig in (signal.SIGINT, signal.SIGTERM):  # the e-stop: no command after this
        signal.signal(sig, r.estop)
    for i in range(args.episodes):
        try:
            s = r.episode(i, seed=args.seed + i, reset=args.reset)
        except (ConnectionError, ValueError) as e:  # the logs written so far stay
            return _fail("deploy", e)
        ev = {k: v for k, v in s["events"].items() if v}
        reward = "-" if s["reward"] is None else f"{s['reward']:.2f}"
        rs = s["reset"]
        how = (f"reset {rs['policy']} pick-up {rs['steps'].get('pickup', 0)} + roll "
               f"{rs['steps'].get('roll', 0)} steps, " if rs["mode"] == "learned" else "")
        print(f"episode {i + 1}/{args.episodes}: {how}{s['steps']} steps, reward {reward}, "
              f"classifier success {s['classifier_success']}, overruns "
              f"{s['events']['overrun']}, events {json.dumps(ev)} -> {s['log']}", flush=True)
        if r.stopped:
            print("deploy: e-stop; no further commands sent", flush=True)
            return 130
    return 0
