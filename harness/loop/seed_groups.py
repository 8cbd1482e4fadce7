"""A per-seed function that, when vmapped over seeds, runs them in groups one after another.

Why: vmapped over seeds, the conv encoders' convolutions become grouped convolutions (one
filter set per seed), and the GPU runs their gradients far slower than the same
convolutions one seed at a time. On an H100 (analysis/benchmarks, 2026-12-15) one pixel
update of 8 vmapped seeds takes 194 ms; the same 8 seeds one after another 116 ms (276
against 165 critic updates/s). The training loop is written for one seed and vmapped as a
whole (env step, replay, update); `in_groups` lets one piece of it, the agent update, leave
the vmap and run as `lax.map(batch_size=group)` over the seeds, while the rest stays
vmapped. Arguments that are not batched (shared by every seed) are closed over, not copied.

Only the way the seeds are scheduled changes, not what is computed: the results equal the
plain vmap's up to float rounding (tests/test_seed_groups.py).
"""

from __future__ import annotations

from typing import Callable

import jax
from jax import custom_batching


def in_groups(fn: Callable, group: int) -> Callable:
    """`fn` unchanged when called directly; under `jax.vmap`, the batch runs `group` lanes
    at a time (`group` 0: all at once, the plain vmap). Positional arguments only."""
    if group < 0:
        raise ValueError(f"group={group!r}: allowed 0 (all lanes at once) or >= 1")
    if group == 0:
        return fn
    wrapped = custom_batching.custom_vmap(fn)

    @wrapped.def_vmap
    def rule(axis_size, in_batched, *args):
        flat, tree = jax.tree.flatten(list(args))
        flags = jax.tree.leaves(list(in_batched))
        mapped = [x for x, b in zip(flat, flags) if b]

        def one(lanes):
            it = iter(lanes)
            full = [next(it) if b else x for x, b in zip(flat, flags)]
            return fn(*jax.tree.unflatten(tree, full))

        # names the map's body (in profiles and HLO); a functools.partial by its function's
        name = getattr(fn, "__name__", None) or getattr(getattr(fn, "func", None), "__name__",
                                                       "fn")
        one.__name__ = f"{name}_in_groups"

        if group >= axis_size:
            out = jax.vmap(one)(mapped)
        else:
            out = jax.lax.map(one, mapped, batch_size=group)
        return out, jax.tree.map(lambda _: True, out)

    return wrapped
