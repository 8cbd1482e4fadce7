"""Where a compiled program's device time goes, from a `jax.profiler` trace.

Why: the kernel census (`harness.bench.hlo_census`) says how many kernels an update launches,
not how long each runs. This runs the program under the profiler, reads the trace back
with `jax.profiler.ProfileData` (no TensorBoard needed; the GPU machine has nothing to
install), keeps the events that carry an `hlo_op` stat (one per kernel, or per thunk on
the CPU), and charges each event's duration to the code scope of its HLO instruction
(`hlo_census.scope` of the instruction's `op_name`). `busy_fraction` is the union of the
kernel intervals over the traced wall time: well below 1 means the device waits on
launches, not on arithmetic.
"""

from __future__ import annotations

import glob
import re
import tempfile
import time
from collections import defaultdict

from harness.bench import hlo_census

_NAMED = re.compile(r'^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?\s([a-z][a-z0-9\-]*)\(')


def op_names(hlo_text: str) -> dict[str, tuple[str, str]]:
    """instruction name -> (opcode, op_name metadata) for every instruction of the text."""
    out = {}
    for line in hlo_text.splitlines():
        m = _NAMED.match(line)
        if m:
            meta = hlo_census._OPNAME.search(line)
            out[m.group(1)] = (m.group(2), meta.group(1) if meta else "")
    return out


def events(xspace_path: str, module_prefix: str = "jit_") -> tuple[list, dict]:
    """-> ((hlo_op, start_ns, duration_ns) of every event of modules named
    `module_prefix...`, {line name: event count} of the planes read). Device planes when the
    trace has any, else the host (CPU backend). When no device event names its HLO
    instruction (kernels replayed from a CUDA graph may not), the device lines' events are
    kept under "kernel:NAME", so the time is still counted, by kernel name."""
    import jax

    data = jax.profiler.ProfileData.from_file(xspace_path)
    planes = [p for p in data.planes if p.name.startswith("/device:")]
    device = bool(planes)
    planes = planes or [p for p in data.planes if p.name.startswith("/host:CPU")]
    out, unnamed, lines = [], [], {}
    for plane in planes:
        for line in plane.lines:
            evs = list(line.events)
            lines[f"{plane.name}/{line.name}"] = len(evs)
            for e in evs:
                stats = dict(e.stats)
                op, module = stats.get("hlo_op"), str(stats.get("hlo_module", ""))
                if op and module.startswith(module_prefix):
                    out.append((str(op), int(e.start_ns), int(e.duration_ns)))
                elif device and not line.name.startswith("XLA"):  # "XLA Ops" etc. repeat
                    unnamed.append((f"kernel:{e.name}", int(e.start_ns), int(e.duration_ns)))
    return (out or unnamed), lines


def _union_ns(evs) -> int:
    total, end = 0, None
    for _, start, dur in sorted(evs, key=lambda e: e[1]):
        stop = start + dur
        if end is None or start >= end:
            total, end = total + dur, stop
        elif stop > end:
            total, end = total + stop - end, stop
    return total


def summarise(evs, hlo_text: str, wall_ns: int, per: int = 1, depth: int = 4,
              top: int = 20) -> dict:
    """Milliseconds per `per` (e.g. per update) by top-level code scope (all of them), by
    scope `depth` components deep, by opcode and by instruction (the largest `top` of
    each), with the busy fraction and how much no instruction claimed."""
    names = op_names(hlo_text)
    by_scope, by_op, by_kernel = defaultdict(int), defaultdict(int), defaultdict(int)
    by_area = defaultdict(int)
    unknown = 0
    for op, _, dur in evs:
        opcode, op_name = names.get(op, (None, ""))
        if opcode is None:
            unknown += dur
            opcode = "?"
        by_area[hlo_census.scope(op_name, 1)] += dur
        by_scope[hlo_census.scope(op_name, depth)] += dur
        by_op[opcode] += dur
        by_kernel[op] += dur

    def largest(d, n=top):
        return sorted(d.items(), key=lambda kv: -kv[1])[:n]

    def ms(d, n=top):
        return {k: v / 1e6 / per for k, v in largest(d, n)}

    busy = _union_ns(evs)
    return {"wall_ms": wall_ns / 1e6 / per, "kernel_ms": sum(d for *_, d in evs) / 1e6 / per,
            "busy_fraction": busy / wall_ns if wall_ns else None,
            "events": len(evs) / per, "unattributed_ms": unknown / 1e6 / per,
            "ms_by_area": ms(by_area, len(by_area)), "ms_by_scope": ms(by_scope),
            "ms_by_op": ms(by_op),
            # [instruction, opcode, scope, ms], largest first (a list keeps the order)
            "top_kernels": [[k, names.get(k, ("?", ""))[0],
                             hlo_census.scope(names.get(k, ("", ""))[1], depth), v / 1e6 / per]
                            for k, v in largest(by_kernel)]}


def profile(thunk, hlo_text: str, per: int = 1, depth: int = 4) -> dict:
    """Run `thunk` (already compiled and warm) once under the profiler and summarise it."""
    import jax

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            t0 = time.perf_counter_ns()
            jax.block_until_ready(thunk())
            wall = time.perf_counter_ns() - t0
        paths = glob.glob(f"{d}/**/*.xplane.pb", recursive=True)
        if not paths:
            raise RuntimeError(f"jax.profiler wrote no .xplane.pb under {d}")
        evs, lines = events(paths[0])
    return {**summarise(evs, hlo_text, wall, per=per, depth=depth), "trace_lines": lines}
