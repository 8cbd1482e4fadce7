"""run.envs_per_seed: each seed's agent acts in several envs side by side (beyond the
paper). Every live env's transition must get its own agent update (updates per transition
stay agent.utd), every env its own ring row and episode count, and a finished run's rows
must come back as prior data. State-based with the ground-truth reward (cheap CPU
compiles); one compiled program, shared with the training run below."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from algos import replay
from harness import config, lanes as lanes_lib, prior as prior_lib, train
from harness.loop import iteration as loop_lib

# absolute finger targets: uniform random actions drop the object early in some episodes
# (delta ones, the training default, hardly ever do), so envs and seeds end at different
# steps here and in tests/test_scratch_arm.py, which shares this program
SETS = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True,
        "env.action_mode": "absolute", "run.seeds": 2, "run.envs_per_seed": 2}
NEVER = jnp.full((2,), 2**30, jnp.int32)


@pytest.fixture(scope="module")
def cfg():
    return config.build("smoke", "valve_pose_a", SETS)


def test_one_update_per_transition_and_one_ring_row_per_env(cfg):
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    prior = c.programs.prior.init()
    carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))
    carry, m = c.iteration(carry, prior, {}, jnp.asarray(False), {},
                           jnp.zeros((2,), jnp.int32), NEVER)  # warm-up: stored, no updates
    warm = np.asarray(carry.env_steps)
    assert (np.asarray(carry.agent.step) == 0).all() and (warm >= 2).all()
    steps = [warm]
    for _ in range(2):
        carry, m = c.iteration(carry, prior, {}, jnp.asarray(True), {},
                               jnp.zeros((2,), jnp.int32), NEVER)
        steps.append(np.asarray(carry.env_steps))
    env_steps = np.asarray(carry.env_steps)
    np.testing.assert_array_equal(np.asarray(m["episode_steps"]), steps[2] - steps[1])
    # an agent update for every transition of the learning iterations, however the two
    # envs' episodes ended (a drop ends one env's episode early; the other's goes on)
    np.testing.assert_array_equal(np.asarray(carry.agent.step), env_steps - warm)
    assert (np.asarray(carry.episodes) == 3 * 2).all()
    L = cfg.run.episode_length
    assert (env_steps <= 3 * 2 * L).all()
    # two ring rows a seed, every transition sampleable, each row holding 3 episodes' worth
    valid = np.asarray(carry.online.valid)  # [seeds, envs, slots]
    assert valid.shape == (2, 2, cfg.run.online_capacity // 2)
    np.testing.assert_array_equal(valid.sum((1, 2)), env_steps)
    assert (valid.sum(2) >= 3).all()
    assert int(np.asarray(carry.online.added).sum()) == int(env_steps.sum())


def test_run_saves_each_env_row_as_prior_data(cfg, tmp_path):
    out = tmp_path / "run"
    rows = train.train(cfg, out, log=lambda *a: None)
    assert sorted(p.name for p in out.glob("buffer-seed*.npz")) == [
        f"buffer-seed{s}-env{e}.npz" for s in range(2) for e in range(2)]
    assert {r["chunk"] for r in rows} == {0, 1}
    assert all(r["env_step"] >= cfg.run.eval_every * (r["chunk"] + 1) for r in rows)
    # a later run draws its prior transitions from all four rings
    later = config.build("smoke", "valve_pose_b", SETS)
    prior = train.load_priors(later, [out], 30)
    assert int(np.asarray(prior.valid).sum()) == 30
    assert set(np.asarray(prior.data["task_id"])[np.asarray(prior.valid)].tolist()) == {
        train.TASK_IDS["valve_pose_a"]}
    # two prior groups in one ring (a sweep's fused runs): a lane reading group 1 draws, key
    # for key, the rows a run with only group 1's prior data draws from its own ring
    two = config.build("smoke", "valve_pose_b", {**SETS, "run.prior_groups": 2})
    fused = train.load_priors(two, [[out], [out]], [30, 20])
    alone = train.load_priors(later, [out], 20)
    src, valid = np.asarray(fused.data["source"][0]), np.asarray(fused.valid[0])
    assert [int(valid[src == g].sum()) for g in (0, 1, -1)] == [30, 20, 0]

    def sample(state, g):
        example = jax.tree.map(lambda x: x[0, 0], {k: v for k, v in state.data.items()
                                                    if k not in replay.PRIOR_FIELDS})
        ring = replay.make_prior_buffer(state.valid.shape[1], example,
                                        extra_fields=(prior_lib.OBJECT_FIELD,))
        return ring.sample(replay.of_source(state, g), jax.random.PRNGKey(5), 64)

    got, want = sample(fused, 1), sample(alone, 0)
    assert (np.asarray(got.pop("source")) == 1).all()
    assert (np.asarray(want.pop("source")) == 0).all()
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.asarray(replay.of_source(fused, -1).valid).any()
    # a run of both groups (one seed each: this file's program shapes, so its compile is
    # the cache's) trains each group's lane and, finished, reads its nested priors back
    both = config.build("smoke", "valve_pose_a", {**SETS, "run.seeds": 1,
                                                  "run.prior_groups": 2})
    args = dict(priors=[[out], [out]], init_transitions=[30, 20], log=lambda *a: None)
    got = train.train(both, tmp_path / "both", **args)
    assert sorted({(r["arm"], r["seed"]) for r in got}) == [("prior/0", 0), ("prior/1", 0)]
    assert train.train(both, tmp_path / "both", **args) == got
    with pytest.raises(train.RunError, match="run.prior_groups=2: allowed only with 2 groups"):
        train.train(both, tmp_path / "one", priors=[out], init_transitions=30)


@pytest.mark.parametrize("value,allowed", [(0, "an int >= 1 dividing"),
                                           (3, "an int >= 1 dividing"), (2.5, "an integer")])
def test_bad_envs_per_seed_names_the_field(value, allowed):
    with pytest.raises(ValueError, match=rf"run.envs_per_seed=.*allowed {allowed}"):
        config.build("smoke", "valve_pose_a", {**SETS, "run.envs_per_seed": value})


def test_envs_per_seed_is_part_of_the_run_id():
    assert config.preset("smoke").run_id == "valve_pose_a-b61be963f3"  # see test_seed_groups
    assert config.build("smoke", "valve_pose_a", {"run.envs_per_seed": 2}).run_id != \
        config.preset("smoke").run_id


def test_loop_benchmark_times_several_envs_a_seed(cfg, tmp_path):
    """`reboot bench loop --envs-per-seed 2 --set env.action_mode=absolute`: this file's
    config, so its compiled program is reused (lanes.compiled's cache)."""
    import json

    from analysis import benchmarks
    from harness.bench import suite as bench

    absolute = {"env.action_mode": "absolute"}
    path = bench.loop("valve_pose_a", (2,), (0,), False, 32, 1, "smoke", out_dir=tmp_path,
                      log=lambda *_: None, envs_per_seed=(2,), sets=absolute)
    (e,) = json.loads(path.read_text())["entries"]
    assert e["set"] == absolute
    with pytest.raises(ValueError, match="^--set: allowed only when timing"):
        bench.loop("valve_pose_a", (2,), (0,), False, 32, 1, "smoke", out_dir=tmp_path / "m",
                   memory=True, sets=absolute)
    assert not (tmp_path / "m").exists()
    L = cfg.run.episode_length
    assert e["envs_per_seed"] == 2 and 0 < e["env_steps"] <= 2 * 2 * L
    # one iteration: every env of every seed waits for the longest episode
    assert e["loop_steps"] <= L and e["env_steps"] <= 2 * 2 * e["loop_steps"]
    (row,) = [r for r in benchmarks.table(tmp_path).splitlines() if "training loop" in r]
    assert "2 seeds, 2 envs a seed, UTD 2" in row and "env.action_mode=absolute" in row


def test_loop_memory_account_from_shapes(cfg):
    """`reboot bench loop --memory`: the real iteration's account from shapes (this file's
    config, one compile): per-seed online rings, one shared prior ring, the carry donated;
    the fit is the per-seed slope between two entries."""
    from harness.bench import loop as bench_loop

    e = bench_loop.memory(cfg)
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    nbytes = lambda t: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(t))
    assert e["online_bytes"] == 2 * nbytes(jax.eval_shape(c.programs.online.init))
    assert e["prior_bytes"] == nbytes(jax.eval_shape(c.programs.prior.init)) > 0
    assert e["program_bytes"] >= e["carry_bytes"] >= e["online_bytes"] > 0
    assert e["program_alias_bytes"] > 0  # the carry is donated
    a = {"seeds": 1, "program_bytes": 10 * 2**30}
    b = {"seeds": 8, "program_bytes": 45 * 2**30}
    f = bench_loop.fit(a, b, pool=60 * 2**30)
    assert f["bytes_per_seed"] == 5 * 2**30 and f["fixed_bytes"] == 5 * 2**30
    assert f["seeds_that_fit"] == 11


def test_pixel_vice_bc_reset_iteration_with_two_envs_traces():
    """Pixels, VICE rewards and BC pick-up resets with two envs a seed: the resets run per
    env, the classifier takes a step per episode, the ring has a row per env. Traced only
    (shapes): compiling this program is minutes on a CPU."""
    cfg = config.build("smoke", "valve_pose_a", {
        "run.seeds": 2, "run.envs_per_seed": 2, "reset.oracle": False,
        "reset.pickup_steps": 3, "reset.roll_steps": 2})
    p = loop_lib.make_programs(cfg, max(cfg.run.prior_capacity, 4), seed_axis=lanes_lib.SEED_AXIS)
    policy = jax.eval_shape(lambda k: p.bc.init(k).params, jax.random.PRNGKey(0))
    resets = {"multi": policy, "single": policy,
              "weights": jax.ShapeDtypeStruct((3,), jnp.float32)}
    args = lanes_lib.iteration_inputs(p, cfg, resets)
    carry, s = args[0], cfg.run.image_size
    out, m = jax.eval_shape(jax.vmap(p.iteration, in_axes=lanes_lib.ITERATION_AXES,
                                     axis_name=lanes_lib.SEED_AXIS), *args)
    assert jax.tree.map(lambda a: a.shape, out) == jax.tree.map(lambda a: a.shape, carry)
    assert out.online.valid.shape == (2, 2, cfg.run.online_capacity // 2)
    assert out.online.data["obs"]["palm"].shape == (2, 2, cfg.run.online_capacity // 2, s, s, 3)
    assert m["vice_accuracy"].shape == (2,) and m["episode_steps"].shape == (2,)
