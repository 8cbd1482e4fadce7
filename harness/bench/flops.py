"""Floating-point work of a JAX function, counted from its jaxpr: matmuls and convolutions
only (`dot_general`, `conv_general_dilated`), 2 FLOPs per multiply-add.

Why: a rate in updates/s says nothing about how far a program is from what the card can
do. Dividing this count by the measured time gives the achieved TFLOP/s, to set against
the card's peak and against what a target rate would need. XLA's own cost analysis counts
a loop body once whatever its trip count (the UTD critic steps are a scan), so the count
here walks the jaxpr instead and multiplies each `scan` body by its length. A `while`
body has no static trip count: it is counted once and reported in `while_loops`. Of a
`cond`'s branches the most expensive one is counted. Elementwise work is left out: next
to the matmuls of these networks it is small in FLOPs (though not in memory traffic).
"""

from __future__ import annotations

import math

import jax


def _dot_flops(eqn) -> int:
    (lc, _), _ = eqn.params["dimension_numbers"]
    lhs = eqn.invars[0].aval.shape
    return 2 * math.prod(eqn.outvars[0].aval.shape) * math.prod(lhs[d] for d in lc)


def _conv_flops(eqn) -> int:
    """Each output element is a dot product over one output feature's slice of the kernel
    (kernel spatial size x its input features): true for grouped, batch-grouped (weight
    gradient) and dilated forms alike. Dilation zeros are counted as work."""
    rhs = eqn.invars[1].aval.shape
    out_feature_dim = eqn.params["dimension_numbers"].rhs_spec[0]
    per_output = math.prod(rhs) // rhs[out_feature_dim]
    return 2 * math.prod(eqn.outvars[0].aval.shape) * per_output


def _sub_jaxprs(value):
    """Jaxprs held in an equation's parameter (closed or open; by shape, since the
    classes' public home moves between jax versions)."""
    if hasattr(value, "eqns"):
        yield value
    elif hasattr(getattr(value, "jaxpr", None), "eqns"):
        yield value.jaxpr
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _sub_jaxprs(v)


def _count(jaxpr, tally: dict) -> int:
    total = 0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            total += _dot_flops(eqn)
        elif name == "conv_general_dilated":
            total += _conv_flops(eqn)
        elif name == "cond":
            total += max(_count(b.jaxpr, tally) for b in eqn.params["branches"])
        else:
            inner = sum(_count(j, tally) for v in eqn.params.values() for j in _sub_jaxprs(v))
            if name == "scan":
                inner *= eqn.params["length"]
            elif name == "while" and inner:
                tally["while_loops"] += 1
            total += inner
    return total


def count(fn, *args) -> dict:
    """-> {"flops": matmul + conv FLOPs of one call of `fn(*args)`, "while_loops": how
    many while bodies were counted once}. `args` may be arrays or `jax.ShapeDtypeStruct`s."""
    tally = {"while_loops": 0}
    flops = _count(jax.make_jaxpr(fn)(*args).jaxpr, tally)
    return {"flops": flops, **tally}
