"""`reboot bench update --seed-batch`: seeds run as groups of vmapped seeds one group after
another must compute what the all-vmapped program computes (only the schedule differs)."""

import jax
import numpy as np

from algos.rlpd import RLPDConfig
from harness import bench_update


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
