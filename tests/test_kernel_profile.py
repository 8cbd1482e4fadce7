"""Device time by code scope (`harness.bench.kernel_profile`) and the pixel-memory benchmark's
training-like program: hand-built events with known sums, then real traces on the CPU."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from harness.bench import kernel_profile

HLO = """HloModule jit_run

ENTRY %main (p: f32[4]) -> f32[4] {
  %p = f32[4] parameter(0)
  %fusion.1 = f32[4] fusion(%p), kind=kLoop, calls=%f1, metadata={op_name="jit(run)/Critic.encode/Conv_0/conv"}
  %custom-call.2 = f32[4] custom-call(%fusion.1), custom_call_target="x", metadata={op_name="jit(run)/transpose(jvp(Critic.encode))/Conv_0/conv"}
  ROOT %fusion.3 = f32[4] fusion(%custom-call.2), kind=kLoop, calls=%f3, metadata={op_name="jit(run)/Actor/Dense_0/dot"}
}
"""


def test_summary_charges_each_event_to_its_instructions_scope():
    # (hlo_op, start_ns, duration_ns): two overlapping on [0, 300), one at [500, 600),
    # one the program text does not name
    evs = [("fusion.1", 0, 200), ("custom-call.2", 100, 200), ("fusion.3", 500, 100),
           ("other.9", 700, 50)]
    s = kernel_profile.summarise(evs, HLO, wall_ns=1000, per=2, depth=2)
    assert s["wall_ms"] == pytest.approx(1000 / 1e6 / 2)
    assert s["kernel_ms"] == pytest.approx(550 / 1e6 / 2)
    assert s["busy_fraction"] == pytest.approx((300 + 100 + 50) / 1000)
    assert s["unattributed_ms"] == pytest.approx(50 / 1e6 / 2)
    assert s["ms_by_scope"]["Critic.encode/Conv_0"] == pytest.approx(200 / 2e6)
    assert s["ms_by_scope"]["bwd:Critic.encode/Conv_0"] == pytest.approx(200 / 2e6)
    assert s["ms_by_scope"]["Actor/Dense_0"] == pytest.approx(100 / 2e6)
    assert s["ms_by_area"] == pytest.approx({"Critic.encode": 200 / 2e6, "bwd:Critic.encode":
                                             200 / 2e6, "Actor": 100 / 2e6,
                                             "(unnamed)": 50 / 2e6})
    assert s["ms_by_op"] == pytest.approx({"fusion": 300 / 2e6, "custom-call": 200 / 2e6,
                                           "?": 50 / 2e6})
    assert [k[0] for k in s["top_kernels"]][:2] == ["fusion.1", "custom-call.2"]
    assert s["top_kernels"][1][1:3] == ["custom-call", "bwd:Critic.encode/Conv_0"]


def test_a_real_trace_names_the_scopes_that_ran():
    def run(x):  # jit(run) is plumbing to `scope`, as in the benchmark programs
        with jax.named_scope("heavy"):
            y = jnp.tanh(x @ x)
        with jax.named_scope("light"):
            return jnp.sum(y * 2.0)

    x = jnp.ones((384, 384))
    compiled = jax.jit(run).lower(x).compile()
    jax.block_until_ready(compiled(x))
    s = kernel_profile.profile(lambda: compiled(x), compiled.as_text())
    assert s["events"] >= 1 and 0 < s["busy_fraction"] <= 1.5  # host threads may overlap
    assert s["unattributed_ms"] < s["kernel_ms"]
    # XLA may fuse both scopes into one kernel named after either; nothing else ran
    assert s["ms_by_scope"] and {k.split("/")[0] for k in s["ms_by_scope"]} <= {
        "heavy", "light"}, s["ms_by_scope"]


def test_pixel_memory_program_donates_the_online_buffer():
    """The training loop donates its carry; the benchmark's program must too, or it
    measures a copy of the buffer that training never makes."""
    from algos.rlpd import RLPDConfig
    from harness.bench import update as bench_update

    # one seed and UTD 4: the case where XLA once copied the whole image buffer inside the
    # loop (two dynamic-update-slices per add); shapes only, nothing allocated
    cfg = RLPDConfig(batch_size=4, utd=4, num_critics=2, hidden=(8, 8),
                     encoder_kwargs=(("features", (4, 4, 4, 4)),))
    m = {c: bench_update.memory(1, cfg, online_capacity=c, prior_capacity=16, image_size=16,
                                execute=False, log=lambda *_: None) for c in (64, 4096)}
    per_slot = m[64]["bytes_per_transition"]
    assert per_slot == pytest.approx(2 * 16 * 16 * 3 + (50 + 16 + 2) * 4, rel=0.02)
    for c, e in m.items():
        assert e["program_alias_bytes"] >= c * per_slot  # updated in place
    # scratch may grow with capacity by the sampler's per-slot weights, never by a copy
    growth = (m[4096]["program_temp_bytes"] - m[64]["program_temp_bytes"]) / (4096 - 64)
    assert growth < 0.1 * per_slot, growth
