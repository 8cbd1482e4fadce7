"""`reboot bench kill-resume`: how often a training run killed with SIGKILL at a random
point, then resumed, ends exactly where an uninterrupted run does.

The subject is a smoke run (`config.preset("smoke")`: pixels, VICE, two chunks) in a child
process. Kill points are drawn from the phases an uninterrupted child reports through
`train`'s `progress` callback: `launch` (imports, config, goal images, before `start`),
`start` (the first compile and iterations), `iteration`, `evaluate`, `checkpoint` (orbax
writing, the pointer moving), `chunk` (results written, the next chunk's iterations) and
`buffers` (the prior-data files, then DONE). A phase kind is drawn uniformly, then one of
its occurrences, then a delay uniform over that phase's length in the reference run; the
child arms a timer at that event and SIGKILLs itself when it fires. The run is then
resumed in a fresh child and compared with the reference: result rows (wall time aside),
the whole final carry (parameters, optimisers, buffers, RNG) and the saved buffer files.

Two uninterrupted runs come first: the first fills the compilation cache (so a trial's
phases last as long as the reference's), the second is the reference timeline, and the two
must agree (else no comparison means anything).
"""

from __future__ import annotations

import json
import os
import pathlib
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from harness.bench.record import DEFAULT_OUT, Record

KINDS = ("launch", "start", "iteration", "evaluate", "checkpoint", "chunk", "buffers")
PRESET, TASK = "smoke", "valve_pose_a"


def child(out: str, events: str, kill: str = "") -> None:
    """The subject: one smoke run into `out`, each progress event appended to `events`
    (JSON lines: event, unix time); `kill` (JSON {event, occurrence, delay_s}, or "")
    SIGKILLs this process `delay_s` after that occurrence of that event."""
    from harness import config, train

    spec = json.loads(kill) if kill else None
    seen: dict[str, int] = {}
    log = open(events, "a")

    def arm(delay: float) -> None:
        if delay <= 0:
            os.kill(os.getpid(), signal.SIGKILL)
        timer = threading.Timer(delay, os.kill, (os.getpid(), signal.SIGKILL))
        timer.daemon = True  # a run that ends first exits: "ended first", not a kill
        timer.start()

    def progress(event: str, info: dict) -> None:
        log.write(json.dumps({"event": event, "t": time.time()}) + "\n")
        log.flush()
        seen[event] = seen.get(event, 0) + 1
        if spec and spec["event"] == event and spec["occurrence"] == seen[event]:
            arm(spec["delay_s"])

    progress("launch", {})
    train.train(config.preset(PRESET), out, progress=progress, log=lambda s: None)


def _run_child(out: pathlib.Path, events: pathlib.Path, env: dict, kill: dict | None = None,
               timeout: float = 1800.0) -> int:
    """-> the child's exit status (0, or -SIGKILL when it killed itself)."""
    code = ("import sys; from harness.bench.kill_resume import child; "
            "child(sys.argv[1], sys.argv[2], sys.argv[3])")
    proc = subprocess.run([sys.executable, "-c", code, str(out), str(events),
                           json.dumps(kill) if kill else ""], env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=timeout)
    if proc.returncode not in (0, -signal.SIGKILL):
        tail = proc.stderr.decode(errors="replace").strip().splitlines()[-1:]
        raise RuntimeError(f"the training child failed (exit {proc.returncode}): "
                           f"{tail[0] if tail else 'no output'}")
    return proc.returncode


def phases(events: list[dict]) -> list[dict]:
    """A reference child's events -> its phases: kind, occurrence (1-based) and length
    (to the next event)."""
    out = []
    seen: dict[str, int] = {}
    for e, nxt in zip(events, events[1:]):
        seen[e["event"]] = seen.get(e["event"], 0) + 1
        if e["event"] in KINDS:
            out.append({"kind": e["event"], "occurrence": seen[e["event"]],
                        "length_s": max(nxt["t"] - e["t"], 0.0)})
    return out


def draw(timeline: list[dict], n: int, rng: random.Random) -> list[dict]:
    """`n` kill points: a phase kind uniformly, one of its occurrences, a delay within it."""
    kinds = sorted({p["kind"] for p in timeline}, key=KINDS.index)
    points = []
    for _ in range(n):
        kind = rng.choice(kinds)
        p = rng.choice([q for q in timeline if q["kind"] == kind])
        points.append({"event": kind, "occurrence": p["occurrence"],
                       "delay_s": round(rng.uniform(0.0, p["length_s"]), 4)})
    return points


def _read_events(path: pathlib.Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _final(run_dir: pathlib.Path) -> dict:
    """What an identical end means: rows (wall time aside), carry leaves, buffer files."""
    import jax

    from harness import rundir
    rows = [{k: v for k, v in r.items() if k != "wall_s"} for r in rundir.read_results(run_dir)]
    carry = [np.asarray(x) for x in jax.tree.leaves(rundir.restore(run_dir).carry)]
    buffers = {}
    for path in sorted(run_dir.glob("buffer-seed*.npz")):
        with np.load(path) as f:
            buffers[path.name] = {k: f[k] for k in f.files}
    return {"rows": rows, "carry": carry, "buffers": buffers, "done": (run_dir / "DONE").exists()}


def _same(x: np.ndarray, y: np.ndarray) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    if x.shape != y.shape or x.dtype != y.dtype:
        return False
    return bool(np.array_equal(x, y, equal_nan=np.issubdtype(x.dtype, np.inexact)))


def compare(a: dict, b: dict) -> dict:
    same_buffers = a["buffers"].keys() == b["buffers"].keys() and all(
        a["buffers"][n].keys() == b["buffers"][n].keys()
        and all(_same(a["buffers"][n][k], b["buffers"][n][k]) for k in a["buffers"][n])
        for n in a["buffers"])
    same_carry = len(a["carry"]) == len(b["carry"]) and all(
        _same(x, y) for x, y in zip(a["carry"], b["carry"]))
    out = {"rows_equal": a["rows"] == b["rows"], "carry_equal": bool(same_carry),
           "buffers_equal": bool(same_buffers), "done": a["done"] and b["done"]}
    out["identical"] = all(out.values())
    return out


def measure(trials: int = 20, seed: int = 0, out_dir=DEFAULT_OUT, work_dir=None,
            log=print) -> pathlib.Path:
    """Reference runs, then `trials` kill + resume trials; -> the JSON record's path."""
    if trials < 1:
        raise ValueError(f"--trials {trials}: must be at least 1")
    work = pathlib.Path(work_dir or tempfile.mkdtemp(prefix="reboot-kill-resume-"))
    work.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(pathlib.Path(__file__).resolve().parents[2])] +
        [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(work / "jax-cache"))
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    rec = Record(out_dir, "reliability-kill-resume", benchmark="reliability",
                 what="kill_resume", preset=PRESET, task=TASK, trials=trials, seed=seed)
    refs = []
    for name in ("warm-up", "reference"):
        run, events = work / name, work / f"{name}.events"
        if (run / "DONE").exists() and events.exists() and \
                _read_events(events)[-1]["event"] == "end":  # from an earlier call
            t0 = _read_events(events)
            refs.append((run, t0[-1]["t"] - t0[0]["t"]))
            continue
        shutil.rmtree(run, ignore_errors=True)
        log(f"kill-resume: uninterrupted {name} run ...")
        t = time.perf_counter()
        events.unlink(missing_ok=True)
        _run_child(run, events, env)
        refs.append((run, time.perf_counter() - t))
    ref = _final(refs[1][0])
    agree = compare(_final(refs[0][0]), ref)
    if not agree["identical"]:
        rec.save(complete=True, reference_agrees=agree)
        raise RuntimeError(f"two uninterrupted runs differ ({agree}): nothing to compare with")
    timeline = phases(_read_events(work / "reference.events"))
    rec.save(reference_s=round(refs[1][1], 1), timeline=timeline)
    rng = random.Random(seed)
    ok = 0
    for i, point in enumerate(draw(timeline, trials, rng)):
        run = work / f"trial-{i:02d}"
        shutil.rmtree(run, ignore_errors=True)
        rc = _run_child(run, work / f"trial-{i:02d}.events", env, kill=point)
        from harness import checkpoint
        at = checkpoint.latest(run) if run.exists() else None
        _run_child(run, work / f"trial-{i:02d}.events", env)  # resume to the end
        result = compare(_final(run), ref)
        ok += result["identical"]
        entry = {**point, "killed": rc == -signal.SIGKILL, "checkpoint_at_kill": at, **result}
        rec.add(entry, identical=ok, done_trials=i + 1)
        log(f"kill-resume: trial {i + 1}/{trials}: {point['event']} #{point['occurrence']} "
            f"+{point['delay_s']:.2f} s, {'killed' if entry['killed'] else 'ended first'}, "
            f"{'identical' if result['identical'] else 'DIFFERENT ' + str(result)}")
        shutil.rmtree(run, ignore_errors=True)
    return rec.save(complete=True, identical=ok, done_trials=trials)
