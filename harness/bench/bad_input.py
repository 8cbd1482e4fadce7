"""`reboot bench bad-input`: generated malformed inputs (harness/bench/bad_input_cases.py)
against the CLI, the config and the files a run or an export leaves, each checked for one
clear line and a non-zero exit, no traceback, and nothing already written changed.

A case runs `harness.cli.main` in a worker process (a case that hangs or runs as if the
input were fine is stopped after `timeout_s` and counted as such); the files of the
fixture copy it touches are hashed before and after.
"""


from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import multiprocessing
import os
import pathlib
import random
import shutil
import tempfile
import traceback

from harness.bench.bad_input_cases import FAMILIES, ROBOT_UNREACHED, Case, generate
from harness.bench.record import DEFAULT_OUT, Record

def _damage(path: pathlib.Path, mode: str, rng: random.Random) -> None:
    if mode == "delete":
        path.unlink()
    elif mode == "empty":
        path.write_bytes(b"")
    elif mode == "truncate":
        data = path.read_bytes()
        cut = len(data) // 2
        # into a line, not at either end of one: whole lines would still be a file
        while cut > 1 and b"\n" in data[cut - 1:cut + 1]:
            cut -= 1
        path.write_bytes(data[:cut])
    elif mode == "lines":  # the first half of its lines, each whole: a file that parses
        lines = path.read_bytes().splitlines(keepends=True)
        path.write_bytes(b"".join(lines[:len(lines) // 2]))
    elif mode == "garbage":
        path.write_bytes(bytes(rng.randrange(256) for _ in range(max(path.stat().st_size,
                                                                      64) // 4 or 16)))
    elif mode.startswith("yaml:"):
        path.write_text(mode[5:] + "\n")
    elif mode.startswith("drop:") or mode.startswith("set:"):
        d = json.loads(path.read_text())
        if mode.startswith("drop:"):
            d.pop(mode[5:], None)
        else:
            key, _, value = mode[4:].partition("=")
            d[key] = int(value) if value.isdigit() else value
        path.write_text(json.dumps(d))
    else:
        raise ValueError(f"mode={mode!r}")


def _hashes(root: pathlib.Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def run_case(case: Case, fixtures: dict, scratch: pathlib.Path, seed: int = 0) -> dict:
    """Run one case in this process -> its outcome."""
    from harness.cli import main

    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    subject = scratch / "subject"
    names = {"run": str(subject), "art": str(subject), "new": str(scratch / "new")}
    if case.fixture:
        shutil.copytree(fixtures[case.fixture], subject)
    for other in ("run", "art"):  # a case's other fixture is read only
        if other != case.fixture:
            names[other] = str(fixtures[other])
    rng = random.Random(seed)
    for rel, mode in case.corrupt:
        _damage(subject / rel, mode, rng)
    before = _hashes(scratch)
    argv = [a.format(**names) for a in case.argv]
    out, err = io.StringIO(), io.StringIO()
    escaped = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except BaseException as e:  # noqa: BLE001 - what the measurement is about
            rc, escaped = None, "".join(traceback.format_exception_only(type(e), e)).strip()
            traceback.print_exc()
    after = _hashes(scratch)
    changed = sorted(k for k in before if after.get(k) != before[k])
    created = sorted(k for k in after if k not in before)
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    traceback_seen = escaped is not None or any("Traceback" in ln for ln in lines)
    # a damaged export that deploy loads anyway fails only at the robot it cannot reach:
    # not detected
    undetected = case.family == "artifacts" and any(ROBOT_UNREACHED in ln for ln in lines)
    ok = (rc not in (0, None) and len(lines) == 1 and not traceback_seen and not changed
          and not undetected)
    return {"ok": ok, "rc": rc, "stderr_lines": len(lines), "traceback": traceback_seen,
            "undetected": undetected,
            "escaped": escaped, "changed": changed, "created": created[:5],
            "message": lines[0][:300] if len(lines) == 1 else None,
            "stderr_tail": None if ok else err.getvalue()[-600:]}


def _worker(conn, fixtures: dict, scratch: str) -> None:
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    while True:
        try:
            job = conn.recv()
        except EOFError:  # the measuring process is gone
            return
        if job is None:
            return
        i, case = job
        try:
            result = run_case(Case(**case), fixtures, pathlib.Path(scratch) / f"case-{i}", i)
        except Exception as e:  # noqa: BLE001 - the harness around the case itself failed
            result = {"ok": False, "rc": None, "harness_error": repr(e)}
        conn.send(result)


class Runner:
    """A worker process that runs cases one at a time; one that takes longer than
    `timeout_s` (a hang, or a bad input taken for a good one) is killed and replaced."""

    def __init__(self, fixtures: dict, scratch, timeout_s: float = 120.0):
        self.fixtures, self.scratch, self.timeout = fixtures, str(scratch), timeout_s
        self.ctx = multiprocessing.get_context("spawn")
        self.proc = None

    def _start(self):
        self.conn, child = self.ctx.Pipe()
        self.proc = self.ctx.Process(target=_worker, args=(child, self.fixtures, self.scratch),
                                     daemon=True)
        self.proc.start()

    def __call__(self, i: int, case: Case) -> dict:
        if self.proc is None or not self.proc.is_alive():
            self._start()
        d = dataclasses.asdict(case)
        self.conn.send((i, d))
        # the first case of a worker also pays its imports
        if self.conn.poll(self.timeout + 60.0):
            try:
                return self.conn.recv()
            except EOFError:
                pass
        self.proc.kill()
        self.proc.join()
        self.proc = None
        return {"ok": False, "rc": None, "timed_out": True}

    def close(self):
        if self.proc is not None and self.proc.is_alive():
            self.conn.send(None)
            self.proc.join(10)


def fixtures(work: pathlib.Path, log=print) -> dict:
    """A finished smoke run and its export, made once into `work` (kept for the next
    call)."""
    from harness import cli, config, train
    run, art = work / "fixture-run", work / "fixture-art"
    if not (run / "DONE").exists():
        shutil.rmtree(run, ignore_errors=True)
        log("bad-input: training the smoke run the file cases damage (minutes) ...")
        train.train(config.preset("smoke"), run, log=lambda s: None,
                    progress=lambda e, i: None)
    if not (art / "manifest.json").exists():
        shutil.rmtree(art, ignore_errors=True)
        log("bad-input: exporting it ...")
        with contextlib.redirect_stdout(io.StringIO()):
            if cli.main(["export", str(run), "--out", str(art), "--platforms", "cpu"]) != 0:
                raise RuntimeError("the fixture run's export failed")
    return {"run": str(run), "art": str(art)}


def measure(cases: int = 1000, seed: int = 0, out_dir=DEFAULT_OUT, work_dir=None,
            timeout_s: float = 120.0, log=print) -> pathlib.Path:
    if cases < 1:
        raise ValueError(f"--cases {cases}: allowed an int >= 1")
    work = pathlib.Path(work_dir or tempfile.mkdtemp(prefix="reboot-bad-input-"))
    work.mkdir(parents=True, exist_ok=True)
    fx = fixtures(work, log)
    picked = generate(fx["run"], fx["art"], cases, seed)
    rec = Record(out_dir, "reliability-bad-input", benchmark="reliability", what="bad_input",
                 cases=cases, seed=seed, timeout_s=timeout_s)
    runner = Runner(fx, work / "scratch", timeout_s)
    tally = {f: {"cases": 0, "ok": 0} for f in FAMILIES}
    try:
        for i, case in enumerate(picked):
            result = runner(i, case)
            t = tally[case.family]
            t["cases"] += 1
            t["ok"] += bool(result["ok"])
            entry = {**case.to_json(), **result}
            if result["ok"]:  # the passing cases: their one line, not the whole entry
                entry = {"family": case.family, "note": case.note, "ok": True,
                         "message": result.get("message")}
            rec.add(entry, tally=tally)
            if not result["ok"]:
                shown = {k: result.get(k) for k in ("rc", "stderr_lines", "traceback", "changed",
                                                     "timed_out", "escaped")}
                log(f"bad-input: case {i} ({case.family}: {case.note}) failed: {shown}")
            if (i + 1) % 50 == 0:
                log(f"bad-input: {i + 1}/{len(picked)} cases, "
                    f"{sum(t['ok'] for t in tally.values())} ok")
    finally:
        runner.close()
    ok = sum(t["ok"] for t in tally.values())
    return rec.save(complete=True, tally=tally, ok=ok)
