"""Count the device kernels an optimised XLA program launches, from its HLO text.

Why: on a GPU a small-batch RL update is often bound by how many kernels it launches, not
by FLOPs; the benchmark files record the count next to the rate so a slow number can be
read without a profiler (the GPU machine has none to install). Each instruction of a
non-fused computation (the entry, loop bodies, called computations) is one launch, except
bookkeeping ops that launch nothing; a `while` body counts once per iteration when XLA
has annotated its trip count (`known_trip_count`), else once.
"""

from __future__ import annotations

import re
from collections import Counter

# opcodes that move no data on the device (or only alias it)
_FREE = frozenset({"parameter", "constant", "get-tuple-element", "tuple", "bitcast",
                   "after-all", "opt-barrier", "partition-id", "replica-id"})
_HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s*.*?\s([a-z][a-z0-9\-]*)\(")
_REF = re.compile(r"\b(calls|to_apply|condition|body)=%?([\w.\-]+)"
                  r"|\b(branch_computations)=\{([^}]*)\}")
_TRIP = re.compile(r'"known_trip_count":\{"n":"(\d+)"\}')
_OPNAME = re.compile(r'op_name="([^"]*)"')
_SHAPE = re.compile(r"=\s*([a-z]+[0-9]*)\[([\d,]*)\]")  # an instruction's (array) result
_BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4,
          "u32": 4, "f32": 4, "s64": 8, "u64": 8, "f64": 8}
# kernels that only move data into another layout: their bytes are what a layout costs
_LAYOUT_OPS = frozenset({"copy", "transpose"})
# path components that name a transformation or loop plumbing, not the code that ran
_PLUMBING = re.compile(r"^(jit\(run\)|jit\(main\)|vmap\(\)|while|body|cond|closed_call|"
                       r"checkpoint|remat|pjit|eval_jaxpr)$")
_WRAP = re.compile(r"^(jit|vmap|jvp|transpose|pjit|remat|checkpoint)\((.*)\)$")


def scope(op_name: str, depth: int = 2) -> str:
    """The code an instruction came from, as the first `depth` named components of its
    `op_name` (transformations unwrapped, `transpose(...)` marked `bwd:`), without the
    primitive itself; "(unnamed)" when nothing but plumbing is left."""
    parts = []
    for raw in op_name.split("/"):
        bwd, x = False, raw
        while (m := _WRAP.match(x)):
            bwd |= m.group(1) == "transpose"
            x = m.group(2)
        if x and not _PLUMBING.match(raw) and not _PLUMBING.match(x):
            parts.append(("bwd:" if bwd else "") + x)
    return "/".join(parts[:-1][:depth]) or "(unnamed)"


def _computations(hlo: str) -> tuple[dict[str, list[str]], str]:
    comps, entry, name = {}, None, None
    for line in hlo.splitlines():
        if name is None:
            m = _HEADER.match(line)
            if m:
                name = m.group(2)
                comps[name] = []
                entry = name if m.group(1) else entry
        elif line.strip() == "}":
            name = None
        else:
            comps[name].append(line)
    if entry is None:
        raise ValueError("hlo: no ENTRY computation found (pass compiled.as_text())")
    return comps, entry


def census(hlo: str) -> dict:
    """-> {"kernels": launches per run of the program, "by_op": {opcode: launches},
    "by_scope": {where in the code (`scope`): launches}, "layout_bytes": bytes written
    per run by stand-alone copy/transpose kernels (layout changes, not work)}."""
    comps, entry = _computations(hlo)
    counts: Counter = Counter()
    scopes: Counter = Counter()
    layout = [0]

    def walk(name: str, mult: int, depth: int = 0):
        if depth > 64:
            raise ValueError(f"hlo: computation nesting deeper than 64 at {name}")
        for line in comps.get(name, ()):
            m = _INSTR.match(line)
            if not m or m.group(1) in _FREE:
                continue
            op = m.group(1)
            refs = {(k or kb): [r.strip().lstrip("%") for r in (v or vb).split(",")]
                    for k, v, kb, vb in _REF.findall(line)}
            if op == "while":
                trip = _TRIP.search(line)
                walk(refs["body"][0], mult * (int(trip.group(1)) if trip else 1), depth + 1)
                walk(refs["condition"][0], mult * (int(trip.group(1)) if trip else 1), depth + 1)
            elif op in ("call", "conditional"):
                for r in refs.get("to_apply", []) + refs.get("branch_computations", []):
                    walk(r, mult, depth + 1)
            else:
                counts[op] += mult
                if op in _LAYOUT_OPS and (shape := _SHAPE.search(line)):
                    n = 1
                    for d in filter(None, shape.group(2).split(",")):
                        n *= int(d)
                    layout[0] += mult * n * _BYTES.get(shape.group(1), 4)
                name = _OPNAME.search(line)
                scopes[scope(name.group(1)) if name else "(unnamed)"] += mult

    walk(entry, 1)
    return {"kernels": int(sum(counts.values())), "by_op": dict(counts.most_common()),
            "by_scope": dict(scopes.most_common()), "layout_bytes": layout[0]}
