"""`reboot simtwin | deploy | logs`: the robot side's commands (parsed in harness/cli.py)."""

from __future__ import annotations

import json
import signal
import sys


def _fail(cmd: str, e: Exception) -> int:
    print(f"reboot {cmd}: {e}", file=sys.stderr)
    return 2


def main(args) -> int:
    if args.cmd == "simtwin":
        from harness.robot import simtwin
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
        from harness.robot import log
        try:
            out, n = log.recover(args.file)
        except (OSError, ValueError) as e:
            return _fail("logs", e)
        print(f"{args.file} -> {out}: {n} messages salvaged")
        return 0
    return _deploy(args)


def _deploy(args) -> int:
    from harness.robot import artifacts, protocol, runner

    if args.episodes < 1:
        return _fail("deploy", ValueError(f"--episodes {args.episodes}: allowed an int >= 1"))
    try:
        cfg = runner.RunnerConfig(max_step=args.max_step, episode_steps=args.steps)
        arts = artifacts.load(args.art)
        client = protocol.Client(args.robot)
        print("deploy: loading the artifacts and a first inference (seconds) ...", flush=True)
        r = runner.Runner(arts, client, cfg, args.log, log=print)
    except (ValueError, ConnectionError) as e:
        return _fail("deploy", e)
    for sig in (signal.SIGINT, signal.SIGTERM):  # the e-stop: no command after this
        signal.signal(sig, r.estop)
    for i in range(args.episodes):
        s = r.episode(i, seed=args.seed + i)
        ev = {k: v for k, v in s["events"].items() if v}
        reward = "-" if s["reward"] is None else f"{s['reward']:.2f}"
        print(f"episode {i + 1}/{args.episodes}: {s['steps']} steps, reward {reward}, "
              f"classifier success {s['classifier_success']}, overruns "
              f"{s['events']['overrun']}, events {json.dumps(ev)} -> {s['log']}", flush=True)
        if r.stopped:
            print("deploy: e-stop; no further commands sent", flush=True)
            return 130
    return 0
