"""`harness.bench.hlo_census`: kernel launches counted from optimised HLO text."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from harness.bench.hlo_census import census, scope

HLO = """HloModule m

%fused_computation (p0: f32[4]) -> f32[4] {
  %p0 = f32[4]{0} parameter(0)
  %s = f32[4]{0} sine(%p0)
  ROOT %c = f32[4]{0} cosine(%s)
}

%add_f32 (a: f32[], b: f32[]) -> f32[] {
  %a = f32[] parameter(0)
  %b = f32[] parameter(1)
  ROOT %r = f32[] add(%a, %b)
}

%cond (t: (s32[], f32[4])) -> pred[] {
  %t = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%t), index=0
  %k = s32[] constant(3)
  ROOT %lt = pred[] compare(%i, %k), direction=LT
}

%body (t.1: (s32[], f32[4])) -> (s32[], f32[4]) {
  %t.1 = (s32[], f32[4]{0}) parameter(0)
  %x = f32[4]{0} get-tuple-element(%t.1), index=1
  %f = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused_computation
  %g = f32[4]{0} custom-call(%f), custom_call_target="__cublas$gemm", metadata={op_name="jit(run)/while/body/transpose(jvp(Critic.q))/ensemble/Dense_0/dot_general"}
  %j = s32[] get-tuple-element(%t.1), index=0
  ROOT %out = (s32[], f32[4]{0}) tuple(%j, %g)
}

%callee (q: f32[4]) -> f32[4] {
  %q = f32[4]{0} parameter(0)
  ROOT %n = f32[4]{0} negate(%q)
}

ENTRY %main (x.1: f32[4]) -> f32[] {
  %x.1 = f32[4]{0} parameter(0)
  %f0 = f32[4]{0} fusion(%x.1), kind=kLoop, calls=%fused_computation
  %z = s32[] constant(0)
  %init = (s32[], f32[4]{0}) tuple(%z, %f0)
  %w = (s32[], f32[4]{0}) while(%init), condition=%cond, body=%body, backend_config={"known_trip_count":{"n":"3"}}
  %y = f32[4]{0} get-tuple-element(%w), index=1
  %c = f32[4]{0} call(%y), to_apply=%callee
  %zero = f32[] constant(0)
  ROOT %s = f32[] reduce(%c, %zero), dimensions={0}, to_apply=%add_f32
}
"""


def test_counts_launches_per_trip_and_skips_fused_and_bookkeeping_ops():
    got = census(HLO)
    # entry: fusion + reduce + the call's negate; 3 trips of (fusion + gemm) + 3 compares
    assert got["by_op"] == {"fusion": 4, "custom-call": 3, "compare": 3, "negate": 1,
                            "reduce": 1}
    assert got["kernels"] == 12
    # the gemm names its Flax module (backward pass), the loop fusion has no name
    assert got["by_scope"] == {"(unnamed)": 9, "bwd:Critic.q/ensemble": 3}


def test_scope_unwraps_transformations_and_drops_the_primitive():
    name = ("jit(run)/vmap()/while/body/closed_call/transpose(jvp(Critic.encode))/"
            "obs_encoder/enc_palm/Conv_0/conv_general_dilated")
    assert scope(name) == "bwd:Critic.encode/obs_encoder"
    assert scope(name, depth=4) == "bwd:Critic.encode/obs_encoder/enc_palm/Conv_0"
    assert scope("jit(run)/vmap()/while/body/closed_call/jit(_normal)/erf_inv") == "_normal"
    assert scope("jit(run)/vmap()/while/body/closed_call/add") == "(unnamed)"


def test_a_compiled_scan_grows_by_its_body_per_iteration():
    def program(n):
        def f(x):
            return jax.lax.scan(lambda c, _: (jnp.sin(c) @ c + 1.0, None), x, None,
                                length=n)[0]
        return jax.jit(f).lower(jnp.ones((8, 8))).compile().as_text()

    k5, k10, k15 = (census(program(n))["kernels"] for n in (5, 10, 15))
    assert k10 - k5 == k15 - k10 > 0
    assert k5 > (k10 - k5)  # five trips of the body plus what runs once


def test_text_without_entry_is_refused():
    with pytest.raises(ValueError, match="no ENTRY computation"):
        census("HloModule m\n")


def test_update_benchmark_entry_records_kernels_per_update():
    from algos.rlpd import RLPDConfig
    from harness.bench import update as bench_update

    cfg = RLPDConfig(batch_size=8, utd=2, num_critics=2, hidden=(16, 16))
    e = bench_update.throughput("state", 2, cfg, iters=3, capacity=64, split=False,
                                profile=True, log=lambda *_: None)
    assert e["critic_updates_per_s"] > 0 and e["seeds"] == 2
    # an update is dozens of kernels at least (2 critic steps, actor, temperature, Adam)
    assert e["kernels_per_update"] > 20
    assert sum(e["kernels_per_update_by_op"].values()) <= e["kernels_per_update"]
    assert sum(e["kernels_per_update_by_scope"].values()) <= e["kernels_per_update"]
    assert any(k.startswith("bwd:Critic") for k in e["kernels_per_update_by_scope"])
    prof = e["profile_per_update"]  # the same program traced once: time by the same scopes
    assert prof["events"] > 0 and any(k.startswith("bwd:Critic") for k in prof["ms_by_scope"])


def test_layout_bytes_count_stand_alone_copies_per_trip():
    """Copies and transposes outside fusions write their result; inside a loop, once a
    trip; a transpose inside a fusion is part of that kernel, not a layout kernel."""
    hlo = """HloModule m

%fused (p: f32[8,4]) -> f32[4,8] {
  %p = f32[8,4]{1,0} parameter(0)
  ROOT %t = f32[4,8]{1,0} transpose(%p), dimensions={1,0}
}

%cond (t: (s32[], f32[8,4])) -> pred[] {
  %t = (s32[], f32[8,4]{1,0}) parameter(0)
  %i = s32[] get-tuple-element(%t), index=0
  %k = s32[] constant(5)
  ROOT %lt = pred[] compare(%i, %k), direction=LT
}

%body (t.1: (s32[], f32[8,4])) -> (s32[], f32[8,4]) {
  %t.1 = (s32[], f32[8,4]{1,0}) parameter(0)
  %x = f32[8,4]{1,0} get-tuple-element(%t.1), index=1
  %c = f32[8,4]{0,1} copy(%x)
  %j = s32[] get-tuple-element(%t.1), index=0
  ROOT %out = (s32[], f32[8,4]{1,0}) tuple(%j, %c)
}

ENTRY %main (x.1: bf16[2,3,4]) -> f32[4,8] {
  %x.1 = bf16[2,3,4]{2,1,0} parameter(0)
  %tr = bf16[4,3,2]{2,1,0} transpose(%x.1), dimensions={2,1,0}
  %y = f32[8,4]{1,0} constant({...})
  %z = s32[] constant(0)
  %init = (s32[], f32[8,4]{1,0}) tuple(%z, %y)
  %w = (s32[], f32[8,4]{1,0}) while(%init), condition=%cond, body=%body, backend_config={"known_trip_count":{"n":"5"}}
  %v = f32[8,4]{1,0} get-tuple-element(%w), index=1
  ROOT %f = f32[4,8]{1,0} fusion(%v), kind=kLoop, calls=%fused
}
"""
    c = census(hlo)
    assert c["layout_bytes"] == 5 * 32 * 4 + 24 * 2
    assert c["by_op"]["copy"] == 5 and c["by_op"]["transpose"] == 1
