"""A run's lanes split over several devices of one host (harness/engines/devices.py): the same
vmapped iteration partitioned by jax.jit, checked against the one-device run on the CPU
with forced host devices, and sizes that cannot split refused before anything is written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import pytest

from harness import cli, sweep
from harness.engines import devices as placement

STATE_GT = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True}


def test_one_device_is_todays_placement():
    p = placement.over(1, 3)
    x = jax.numpy.arange(3)
    assert p.lanes(x) is x and p.shared(x) is x


def test_sizes_that_cannot_split_are_refused(tmp_path, capsys):
    n = len(jax.local_devices())
    with pytest.raises(ValueError, match=rf"^devices={n + 1}: allowed 1\.\.{n} "):
        placement.over(n + 1, 4)
    out = tmp_path / "run"
    rc = cli.main(["train", "--task", "valve_pose_a", "--preset", "smoke", "--out", str(out),
                   "--devices", str(n + 1)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("reboot train: devices=") and "\n" not in err
    assert not out.exists()  # refused before anything was written
    steps = sweep.plan(sweep.sweeps.load("fig5_pose_b"), tmp_path / "sw", "smoke", seeds=1,
                       init_transitions=20)
    assert sweep.devices_for("local", steps) is None
    assert sweep.devices_for("devices", steps) == n
    assert sweep.devices_for("ray", steps) is None  # Ray places the runs itself
    with pytest.raises(ValueError, match="^--engine 'mpi': allowed local, devices, ray$"):
        sweep.devices_for("mpi", steps)


_CHECKPOINT_ACROSS = textwrap.dedent("""
    import os, sys
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_force_host_platform_device_count=2")
    import jax, jax.numpy as jnp, numpy as np
    from harness import checkpoint
    from harness.engines import devices as placement
    two, one = placement.over(2, 4), placement.single()
    carry = {"w": jnp.arange(4 * 3, dtype=jnp.float32).reshape(4, 3),
             "n": jnp.arange(4, dtype=jnp.int32)}
    # written split over two devices, read back onto one, and the other way round
    checkpoint.save(sys.argv[1] + "/a", 0, two.lanes(carry), [{"chunk": 0}])
    _, back, rows = checkpoint.restore(sys.argv[1] + "/a", one.lanes(carry))
    assert all(len(x.sharding.device_set) == 1 for x in jax.tree.leaves(back))
    checkpoint.save(sys.argv[1] + "/b", 0, carry, rows)
    _, split, _ = checkpoint.restore(sys.argv[1] + "/b", two.lanes(carry))
    assert all(len(x.sharding.device_set) == 2 for x in jax.tree.leaves(split))
    for got in (back, split):
        for k in carry:
            np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(carry[k]))
    # a lane's rows stay on its device: lanes 0-1 on the first, 2-3 on the second
    shards = sorted(split["n"].addressable_shards, key=lambda s: s.device.id)
    assert [np.asarray(s.data).tolist() for s in shards] == [[0, 1], [2, 3]]
    print("ok")
""")


def test_checkpoints_move_between_one_device_and_two(tmp_path):
    """A run's carry written with its lanes over two devices restores onto one, and the
    other way round (what resuming on another device count does). Seconds: no MJX."""
    proc = subprocess.run([sys.executable, "-c", _CHECKPOINT_ACROSS, str(tmp_path)],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-3000:]


_TWO_DEVICES = textwrap.dedent("""
    import json, os, sys
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_force_host_platform_device_count=2")
    import envs  # noqa: F401 - sizes jax's CPU pool first
    import jax
    from harness import config, train
    from harness.engines import devices as placement
    assert len(jax.local_devices()) == 2, jax.local_devices()
    cfg = config.build("smoke", "valve_pose_a", json.loads(sys.argv[2]))
    out, quiet = sys.argv[1], dict(log=lambda s: None, progress=lambda e, i: None)
    # lanes that do not split are refused before anything is written
    try:
        placement.over(2, 3)
        raise SystemExit("3 lanes over 2 devices were not refused")
    except ValueError as e:
        assert str(e).startswith("3 lanes"), e
    one = train.train(cfg, out + "/one", **quiet)
    train.train(cfg, out + "/two", max_chunks=1, devices=2, **quiet)  # stopped, then
    two = train.train(cfg, out + "/two", devices=2, **quiet)  # resumed from its checkpoint
    print(json.dumps({"one": one, "two": two}))
""")


@pytest.mark.slow
def test_two_host_devices_give_the_one_device_run(tmp_path):
    """Two seeds of a state run, on one CPU device and split over two forced host devices
    (stopped after a chunk and resumed): the same rows up to float rounding. About four
    minutes on 2 cores (two programs compile): REBOOT_SLOW=1."""
    proc = subprocess.run([sys.executable, "-c", _TWO_DEVICES, str(tmp_path),
                           json.dumps({**STATE_GT, "run.seeds": 2})],
                          capture_output=True, text=True, timeout=1200,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    one, two = got["one"], got["two"]
    assert len(one) == len(two) == 4
    for a, b in zip(one, two):
        for k in ("seed", "chunk", "env_step", "episodes", "success"):
            assert a[k] == b[k], (k, a, b)
        # per lane the same arithmetic; XLA's partitioned program rounds differently
        # (1e-5 relative seen after 48 env steps, 2026-12-21)
        assert b["return"] == pytest.approx(a["return"], rel=1e-3, abs=1e-4)
