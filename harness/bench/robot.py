"""`reboot bench robot`: what the robot loop costs on this machine.

Inference: the exported policy and classifier (the `small` preset's networks at the asked
image size, fresh weights: latency does not depend on what they learnt) called through
jax.export at batch 1, p50/p99 over many calls. Jitter: `reboot simtwin` in its own
process and the real runner against it for `seconds` at 10 Hz; jitter is how late each
control step starts after its absolute deadline (p50/p99/max), with the overruns counted.
Targets (issue 36): inference p99 <= 5 ms, jitter p99 <= 2 ms.
"""

from __future__ import annotations

import pathlib
import tempfile
import time

import jax
import numpy as np

from harness.bench.record import DEFAULT_OUT, Record

def _artifacts(task: str, image_size: int, out: pathlib.Path):
    from harness import config, export, lanes

    cfg = config.build("small", task, {"run.image_size": image_size})
    c = lanes.compiled(cfg, max(cfg.run.prior_capacity, 4))
    carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(1)))
    at = lambda tree: jax.tree.map(lambda x: x[0], tree)
    nets = export.networks(c.programs, at(carry.agent), at(carry.vice))
    header = {"run": {"run_id": None, "task": task, "seed": 0, "lane": "", "note":
                      "fresh weights (reboot bench robot)"},
              "robot": c.programs.env.robot_spec(), "reset_robot": None, "reset": None,
              "reward": cfg.run.reward, "episode_length": cfg.run.episode_length}
    export.write(out, nets, ("cpu",), header, log=lambda s: None)
    return cfg


def _latency(fn, obs, calls: int) -> dict:
    fn(obs)  # compile
    ms = []
    for _ in range(calls):
        t = time.perf_counter()
        fn(obs)
        ms.append((time.perf_counter() - t) * 1e3)
    return {"calls": calls, "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(np.max(ms))}


def robot(task: str = "valve_pose_a", image_size: int = 64, calls: int = 500,
          seconds: float = 60.0, out_dir=DEFAULT_OUT, log=print) -> pathlib.Path:
    from harness.robot import artifacts, log as robot_log, protocol, runner, simtwin

    if calls < 10 or seconds <= 0:
        raise ValueError(f"calls={calls}, seconds={seconds}: allowed calls >= 10, seconds > 0")
    rec = Record(out_dir, f"robot-{task}", benchmark="robot", task=task,
                 image_size=image_size, backend=jax.default_backend())
    with tempfile.TemporaryDirectory() as tmp:
        art = pathlib.Path(tmp) / "art"
        _artifacts(task, image_size, art)
        arts = artifacts.load(art, platform="cpu")
        ins = arts.manifest["artifacts"]
        rng = np.random.default_rng(0)
        obs = {k: (rng.integers(0, 256, [1] + v["shape"], dtype=np.uint8) if v["dtype"] ==
                   "uint8" else rng.normal(size=[1] + v["shape"]).astype(np.float32))
               for k, v in ins["policy"]["inputs"].items()}
        for name, fn, x in (("policy", arts.policy, obs),
                            ("classifier", arts.classifier,
                             {k: v for k, v in obs.items() if k != "state"})):
            if fn is None:
                continue
            entry = {"what": f"{name}_inference", **_latency(fn, x, calls)}
            rec.add(entry)
            log(f"robot {name} inference ({image_size}px, cpu): p50 {entry['p50_ms']:.2f} ms, "
                f"p99 {entry['p99_ms']:.2f} ms")
        twin, address = simtwin.spawn(task, image_size)
        try:
            hz = arts.manifest["robot"]["control_hz"]
            steps = int(round(seconds * hz))
            r = runner.Runner(arts, protocol.Client(address),
                              runner.RunnerConfig(episode_steps=steps), tmp, log=log)
            summary = r.episode(0)
            timing = [m for t, _, m in robot_log.read(summary["log"]) if t == "/timing"]
        finally:
            twin.terminate()
            twin.wait(timeout=30)
    start_late = np.array([t["start_late_ms"] for t in timing])
    entry = {"what": "loop_jitter", "control_hz": hz, "steps": len(timing),
             "jitter_p50_ms": float(np.percentile(start_late, 50)),
             "jitter_p99_ms": float(np.percentile(start_late, 99)),
             "jitter_max_ms": float(start_late.max()),
             "overruns": summary["events"]["overrun"],
             "events": {k: v for k, v in summary["events"].items() if v}}
    rec.add(entry)
    log(f"robot loop at {hz:g} Hz over {len(timing)} steps: jitter p50 "
        f"{entry['jitter_p50_ms']:.2f} ms, p99 {entry['jitter_p99_ms']:.2f} ms, overruns "
        f"{entry['overruns']}")
    return rec.save(complete=True)
