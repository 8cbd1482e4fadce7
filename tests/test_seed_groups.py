"""run.seed_batch: agent updates of vmapped seeds run in groups one after another
(harness/loop/seed_groups.py). The grouped schedule must compute what the plain vmap computes,
in the wrapper alone and in the training loop; the field is part of the run id. Also
`reboot bench loop`, which times the same compiled iteration (one file: one worker, one
compile)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness import config, lanes as lanes_lib, rundir
from harness.loop import iteration as loop_lib
from harness.loop.seed_groups import in_groups
from tests.test_envs_per_seed import SETS as TWO_ENVS  # 2 seeds x 2 envs: one compile for both

STATE_GT = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True}


def _f(w, x, shared):
    return {"y": jnp.tanh(x @ w["k"] + shared), "n": jnp.sum(w["k"] ** 2)}


@pytest.mark.parametrize("group", [1, 2, 3, 5])
def test_grouped_vmap_equals_vmap(group):
    """5 lanes in groups of 1, 2 (a remainder group), 3 and all; `shared` is not batched."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    w = {"k": jax.random.normal(k1, (5, 4, 3))}
    x = jax.random.normal(k2, (5, 7, 4))
    shared = jax.random.normal(k3, (3,))
    want = jax.vmap(_f, in_axes=(0, 0, None))(w, x, shared)
    got = jax.jit(jax.vmap(in_groups(_f, group), in_axes=(0, 0, None)))(w, x, shared)
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    # called directly (no vmap) it is the function itself
    one = in_groups(_f, group)({"k": w["k"][0]}, x[0], shared)
    np.testing.assert_allclose(one["y"], want["y"][0], rtol=1e-6, atol=1e-6)


def test_negative_group_is_refused():
    with pytest.raises(ValueError, match="group=-1"):
        in_groups(_f, -1)


def test_seed_batch_validated_and_part_of_the_run_id():
    with pytest.raises(ValueError, match=r"run.seed_batch=-2: allowed"):
        config.build("smoke", "valve_pose_a", {"run.seed_batch": -2})
    # RUN_DIR format 2 (2026-12-19): a run id hashes the whole config; these are pinned so
    # an id never changes by accident (a changed id makes every existing RUN_DIR refuse).
    # Changed on purpose on 2026-12-22: training's default env.action_mode became "delta"
    assert config.preset("smoke").run_id == "valve_pose_a-b61be963f3"
    assert config.build("small", "reposition_valve", STATE_GT).run_id == \
        "reposition_valve-a10ebed8d5"
    one = config.build("smoke", "valve_pose_a", {"run.seed_batch": 1})
    assert one.run_id != config.preset("smoke").run_id
    assert config.build("smoke", "valve_pose_a", {"agent.ensemble_input": "broadcast"}
                        ).run_id != config.preset("smoke").run_id
    assert config.from_dict(one.to_dict()) == one


def test_loop_with_seed_groups_learns_what_the_vmap_learns():
    """Two seeds of two envs each, a warm-up and a learning episode: the same parameters,
    counters and ring whether the updates run vmapped together or one seed after the other.
    The vmapped config is test_envs_per_seed's (one xdist group with this file, so its
    compiled iteration serves both).

    Of the floats, only the parameters after one learning episode (and the warm-up rows,
    written before any update) are compared. Grouped and vmapped matmuls may round
    differently (on an AVX2-only CPU they do); actions that differ by a rounding drive the
    contact physics apart (observations by ~2e-3 in ten steps), and Adam's moments follow
    the data. The parameters stay within 1e-6, against a 0.005-0.011 move over the
    episode, so a wrongly wired group (another seed's key, batch or slot) still fails by
    orders of magnitude. A drop that moves by a step between the two would fail it too
    (counters, update counts); none did (2026-12-18)."""
    never = jnp.full((2,), 2**30, jnp.int32)

    def run(seed_batch):
        cfg = config.build("smoke", "valve_pose_a", {**TWO_ENVS, "run.seed_batch": seed_batch})
        c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
        prior = c.programs.prior.init()
        carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))
        carries = []
        for i in range(2):  # the iteration donates its carry: keep host copies
            carry, _ = c.iteration(carry, prior, {}, jnp.asarray(i > 0), {},
                                   jnp.zeros((2,), jnp.int32), never)
            carries.append(jax.tree.map(np.asarray, carry))
        return carries

    (warm, vmapped), (_, grouped) = run(0), run(1)
    assert grouped.episodes.tolist() == [4, 4]  # 2 iterations x 2 envs
    close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    for name in ("critic_params", "target_critic_params", "actor_params", "log_alpha"):
        jax.tree.map(close, getattr(vmapped.agent, name), getattr(grouped.agent, name))
    # counters, ring slots and every integer or boolean leaf: exactly
    for a, b in zip(jax.tree.leaves(vmapped), jax.tree.leaves(grouped)):
        if not np.issubdtype(a.dtype, np.floating):
            np.testing.assert_array_equal(a, b)
    # the warm-up rows, written before any update, are the same transitions
    rows = int(warm.online.ptr.min())  # each env's warm-up rows (a drop ends one early)
    assert rows > 0
    jax.tree.map(lambda a, b: close(a[:, :, :rows], b[:, :, :rows]),
                 vmapped.online.data, grouped.online.data)
    # and the updates did move the parameters
    assert max(np.abs(a - b).max() for a, b in zip(
        jax.tree.leaves(warm.agent.critic_params),
        jax.tree.leaves(grouped.agent.critic_params))) > 1e-3


def test_pixel_vice_iteration_groups_both_learners(monkeypatch):
    """With VICE rewards both the agent update (with its relabelling) and the classifier
    update leave the seed vmap; traced only (shapes), the compiles are the GPU's business."""
    cfg = config.build("smoke", "valve_pose_a", {"run.seeds": 2, "run.seed_batch": 1})
    groups = []
    real_map = jax.lax.map

    def spy(f, xs, **kw):
        groups.append((f.__name__, kw.get("batch_size")))
        return real_map(f, xs, **kw)

    monkeypatch.setattr(jax.lax, "map", spy)
    p = loop_lib.make_programs(cfg, max(cfg.run.prior_capacity, 4), seed_axis=lanes_lib.SEED_AXIS)
    args = lanes_lib.iteration_inputs(p, cfg)
    carry = args[0]
    out, m = jax.eval_shape(jax.vmap(p.iteration, in_axes=lanes_lib.ITERATION_AXES,
                                     axis_name=lanes_lib.SEED_AXIS), *args)
    assert jax.tree.map(lambda a: a.shape, out) == jax.tree.map(lambda a: a.shape, carry)
    assert m["vice_accuracy"].shape == (2,)
    assert set(groups) == {("learn_from_in_groups", 1), ("update_in_groups", 1)}, groups


def test_loop_benchmark_times_the_training_iteration(tmp_path):
    """`reboot bench loop` on the config of the loop test above (`--set` its action mode, so
    its compiled program is reused: same file, same worker): steps counted as the seeds took
    them, and the row."""
    from analysis import benchmarks
    from harness.bench import loop as bench_loop
    from harness.bench import suite as bench

    with pytest.raises(ValueError, match="iterations=0"):
        bench_loop.run(seeds=(2,), iterations=0)
    path = bench.loop("valve_pose_a", (2,), (1,), False, 32, 2, "smoke", out_dir=tmp_path,
                      log=lambda *_: None, envs_per_seed=(2,),
                      sets={"env.action_mode": TWO_ENVS["env.action_mode"]})
    rec = json.loads(path.read_text())
    (e,) = rec["entries"]
    L = config.preset("smoke").run.episode_length
    assert e["seeds"] == 2 and e["seed_batch"] == 1 and not e["pixels"] and rec["complete"]
    assert e["envs_per_seed"] == 2
    # 2 iterations of <= L trips; a trip steps each seed's 2 envs that are still running
    assert 0 < e["env_steps"] <= 2 * 2 * 2 * L and e["env_steps"] / 4 <= e["loop_steps"] <= 2 * L
    assert e["env_steps_per_s"] == pytest.approx(e["env_steps"] / e["seconds"])
    assert e["critic_updates_per_s"] == pytest.approx(e["env_steps_per_s"] * e["utd"])
    (row,) = [r for r in benchmarks.table(tmp_path).splitlines() if "training loop" in r]
    assert "(state, ground-truth reward, `smoke`)" in row
    assert "2 seeds (updates 1 at a time), 2 envs a seed, UTD 2, batch 8" in row


def test_run_dir_written_before_the_new_fields_still_resumes(tmp_path):
    """A config.yaml from before run.seed_batch / agent.ensemble_input lacks their keys; it
    ran their defaults, so the same run resumes, and any real difference still refuses."""
    import yaml

    cfg = config.preset("smoke")
    meta = rundir.meta(cfg, [], None, None)
    old = yaml.safe_load(yaml.safe_dump(meta))
    del old["config"]["run"]["seed_batch"], old["config"]["agent"]["ensemble_input"]
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    assert rundir.check(tmp_path, meta) is True
    other = rundir.meta(config.build("smoke", "valve_pose_a", {"run.seed_batch": 1}), [],
                        None, None)
    with pytest.raises(rundir.RunError, match=r"config\.run\.seed_batch: None -> 1"):
        rundir.check(tmp_path, other)
