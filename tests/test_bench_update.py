"""`reboot bench update --seed-batch`: seeds run as groups of vmapped seeds one group after
another must compute what the all-vmapped program computes (only the schedule differs)."""

import jax
import numpy as np
import pytest

from algos.rlpd import RLPDConfig
from harness.bench import update as bench_update


def test_seed_groups_compute_the_same_updates_as_all_vmapped():
    cfg = RLPDConfig(batch_size=8, utd=2, num_critics=2, hidden=(16, 16))
    s = bench_update._Setup("state", 3, cfg, 16, 64, 64, 64)
    whole = s.program("full", 3)()
    grouped = s.program("full", 3, seed_batch=2)()  # a group of 2, then the remainder of 1
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(grouped)):
        assert a.shape == b.shape and a.shape[0] == 3
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=2e-6)
    losses = np.asarray(whole[1])
    assert losses.shape == (3, 3) and len({tuple(r) for r in losses.round(6)}) == 3


def test_seed_batch_entry_records_its_group_size():
    cfg = RLPDConfig(batch_size=8, utd=2, num_critics=2, hidden=(16, 16))
    e = bench_update.throughput("state", 2, cfg, iters=2, capacity=64, split=False,
                                seed_batch=1, log=lambda *_: None)
    assert e["seed_batch"] == 1 and e["seeds"] == 2 and e["critic_updates_per_s"] > 0


def test_update_flops_match_a_hand_count():
    """State agent, obs 50, actions 16, 2 critics of FC(16, 16), batch 8, UTD 2. Multiply-
    adds per sample: critic member 66*16 + 16*16 + 16 = 1328; actor 50*16 + 16*16 + 2*16*16
    = 1568. A critic step: forward and weight gradients of both members (2 x 2 x 1328), the
    input gradients of their second and last layers (2 x 272), the actor on the next
    observation (1568) and the two drawn target members (2 x 1328). The actor step: actor
    forward and weight gradients (2 x 1568), its layers' input gradients past the first
    (768), both critics forward and their gradient w.r.t. the whole input (2 x 2 x 1328)."""
    cfg = RLPDConfig(batch_size=8, utd=2, num_critics=2, hidden=(16, 16))
    s = bench_update._Setup("state", 1, cfg, 16, 64, 64, 64, abstract=True)
    critic_step = 8 * (2 * 2 * 1328 + 2 * 272 + 1568 + 2 * 1328)
    actor_step = 8 * (2 * 1568 + 768 + 2 * 2 * 1328)
    assert s.update_flops() == {"flops": 2 * (2 * critic_step + actor_step), "while_loops": 0}


def test_memory_entry_survives_the_card_running_out(monkeypatch):
    """An agent count that does not fit keeps XLA's account and says so; any other runtime
    error still raises."""
    cfg = RLPDConfig(batch_size=4, utd=1, num_critics=2, hidden=(8, 8),
                     encoder_kwargs=(("features", (4, 4)), ("strides", (2, 2))))
    real = bench_update._train_like

    class Failing:  # the real compiled program's account; running it fails with `message`
        def __init__(self, compiled, message):
            self.compiled, self.message = compiled, message

        def memory_analysis(self):
            return self.compiled.memory_analysis()

        def __call__(self, *args):
            raise jax.errors.JaxRuntimeError(self.message)

    def failing(message):
        def train_like(s, iters):
            compiled, keys = real(s, iters)
            return Failing(compiled, message), keys
        return train_like

    kw = dict(online_capacity=64, prior_capacity=16, image_size=16, log=lambda *_: None)
    monkeypatch.setattr(bench_update, "_train_like", failing(
        "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 5.29GiB\nsummary"))
    e = bench_update.memory(1, cfg, **kw)
    assert e["executed"] is False and e["out_of_memory"].startswith("RESOURCE_EXHAUSTED")
    assert "summary" not in e["out_of_memory"] and e["program_argument_bytes"] > 0
    assert e["program_bytes"] == (e["program_argument_bytes"] + e["program_output_bytes"]
                                  - e["program_alias_bytes"] + e["program_temp_bytes"])
    assert "peak_bytes_in_use" not in e
    monkeypatch.setattr(bench_update, "_train_like", failing("INTERNAL: something else"))
    with pytest.raises(jax.errors.JaxRuntimeError, match="INTERNAL"):
        bench_update.memory(1, cfg, **kw)
