"""run.auto_reset: an env whose episode ends is reset at once inside the iteration and an
unfinished episode carries over into the next one, so every lane-step is a live env step
(the default loop idles an ended env until the iteration's longest episode ends). State-based,
ground truth, two seeds with two envs each; 40-step episodes under uniform random actions,
which drop the object well inside 40 steps, so resets inside iterations and carried-over
episodes both happen. One compiled program for the whole module."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness import checkpoint, config, lanes as lanes_lib, rundir, train
from harness.loop import iteration as loop_lib

L, E, SEEDS = 40, 2, 2
# absolute finger targets: under uniform random actions they drop the object well inside
# an episode (delta ones, the training default, hardly ever do), which this module needs
SETS = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True,
        "env.action_mode": "absolute",
        "run.seeds": SEEDS, "run.envs_per_seed": E, "run.auto_reset": True,
        "run.episode_length": L, "run.online_capacity": 8 * L, "run.start_steps": L * E,
        "run.eval_every": 2 * L * E, "run.total_env_steps": 4 * L * E,
        "run.eval_episodes": 2}
NEVER = jnp.full((SEEDS,), 2**30, jnp.int32)


@pytest.fixture(scope="module")
def cfg():
    return config.build("smoke", "valve_pose_a", SETS)


@pytest.fixture(scope="module")
def run(cfg):
    """Three iterations (a warm-up one of random actions, then two learning ones) and the
    metrics of each, from one compiled program."""
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    prior = c.programs.prior.init()
    carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(SEEDS)))
    ms, snaps = [], []
    for learn in (False, True, True):
        carry, m = c.iteration(carry, prior, {}, jnp.asarray(learn), {},
                               jnp.zeros((SEEDS,), jnp.int32), NEVER)
        ms.append(jax.tree.map(np.asarray, m))
        # copies: the next iteration donates the carry
        snaps.append({"t": np.array(carry.envs["state"].info["t"]),
                      "obs": np.array(carry.envs["state"].obs["state"]),
                      "ptr": np.array(carry.online.ptr),
                      "valid": np.array(carry.online.valid),
                      "reward": np.array(carry.online.data["reward"])})
    return c, carry, ms, snaps


def test_every_env_steps_every_step_of_an_iteration(run):
    _, carry, ms, _ = run
    # exactly L steps of each of the E envs an iteration, however many episodes ended
    assert [m["episode_steps"].tolist() for m in ms] == [[L * E] * SEEDS] * 3
    np.testing.assert_array_equal(np.asarray(carry.env_steps), 3 * L * E)
    # one agent update per transition of the two learning iterations
    np.testing.assert_array_equal(np.asarray(carry.agent.step), 2 * L * E)
    valid = np.asarray(carry.online.valid)  # [seeds, envs, slots]
    np.testing.assert_array_equal(valid.sum(2), 3 * L)  # every step of every env stored


def test_ended_episodes_are_reset_inside_the_iteration(run):
    _, carry, ms, snaps = run
    ended = sum(m["episodes_ended"] for m in ms)
    # random actions drop the object well inside 40 steps: more episodes end than a loop
    # of one episode per env an iteration could hold
    assert (ended > 3 * E).all(), ended
    # each ended episode leaves its ring row one frame-only slot (its true final frame)
    # inside the written part: counted from the ring, not from the loop's own counter
    valid, ptr = snaps[-1]["valid"], snaps[-1]["ptr"]
    frame_only = np.array([[(~valid[s, e, :ptr[s, e]]).sum() for e in range(E)]
                           for s in range(SEEDS)])
    np.testing.assert_array_equal(frame_only.sum(1), ended)
    np.testing.assert_array_equal(np.asarray(carry.episodes), ended)


def test_unfinished_episodes_carry_over(run):
    """The first step an iteration stores for an env is the state the last one left it in
    (not a fresh reset), for every env caught mid-episode at an iteration's end."""
    _, carry, _, snaps = run
    t = snaps[-1]["t"]
    assert t.shape == (SEEDS, E) and ((t >= 0) & (t < L)).all()
    ptrs = np.stack([snap["ptr"] for snap in snaps])
    assert (np.diff(ptrs, axis=0) > 0).all()  # no wraparound: earlier slots are intact
    ring, valid = np.asarray(carry.online.data["obs"]["state"]), np.asarray(carry.online.valid)
    checked = 0
    for before in snaps[:-1]:
        for s in range(SEEDS):
            for e in range(E):
                if before["t"][s, e] == 0:  # ended on the last step: a fresh episode
                    continue
                slot = before["ptr"][s, e]  # where the next iteration's first step went
                assert valid[s, e, slot]
                np.testing.assert_array_equal(ring[s, e, slot], before["obs"][s, e])
                checked += 1
    assert checked > 0


def test_returns_and_success_are_those_of_the_ended_episodes(run):
    """The first iteration starts every env at step 0: its ended episodes' return is the
    sum of the ring's rewards up to each row's last episode boundary."""
    _, _, ms, snaps = run
    first = snaps[0]
    for s in range(SEEDS):
        total, n = 0.0, 0
        for e in range(E):
            written = first["valid"][s, e, :first["ptr"][s, e]]
            ends = np.flatnonzero(~written)  # frame-only slots: one per ended episode
            n += len(ends)
            if len(ends):
                upto = ends[-1]
                total += float(first["reward"][s, e, :upto][written[:upto]].sum())
        assert n == ms[0]["episodes_ended"][s]
        np.testing.assert_allclose(ms[0]["episode_return_gt"][s], total / max(n, 1),
                                   rtol=1e-5)
    assert all(((m["episode_success_end"] >= 0) & (m["episode_success_end"] <= 1)).all()
               for m in ms)


def test_a_seed_that_sits_out_is_left_unchanged(cfg):
    """`until` reached: the seed's agent, ring, envs, return, key and counters stay as
    they were while the other seed runs its iteration."""
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    prior = c.programs.prior.init()
    carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(SEEDS) + 5))
    carry, _ = c.iteration(carry, prior, {}, jnp.asarray(False), {},
                           jnp.zeros((SEEDS,), jnp.int32), NEVER)
    before = jax.tree.map(np.array, carry)
    until = jnp.asarray([2**30, 0], jnp.int32)  # seed 1 is past its mark
    carry, m = c.iteration(carry, prior, {}, jnp.asarray(True), {},
                           jnp.zeros((SEEDS,), jnp.int32), until)
    assert np.asarray(m["active"]).tolist() == [True, False]
    after = jax.tree.map(np.asarray, carry)
    same = jax.tree.map(lambda a, b: np.array_equal(a[1], b[1]), before, after)
    assert all(jax.tree.leaves(same))
    moved = jax.tree.map(lambda a, b: np.array_equal(a[0], b[0]), before, after)
    assert not moved.env_steps and not moved.envs["state"].obs["state"]
    assert np.asarray(m["episode_steps"]).tolist() == [L * E, 0]


def test_the_carried_episodes_survive_a_checkpoint(run, tmp_path):
    _, carry, _, _ = run
    checkpoint.save(tmp_path, 0, carry, [])
    _, back, _ = checkpoint.restore(tmp_path, carry)
    same = jax.tree.map(lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), carry, back)
    assert all(jax.tree.leaves(same))


def test_a_damaged_or_foreign_checkpoint_is_refused_naming_it(run, tmp_path):
    """A checkpoint of another program's carry (no carried episodes) does not restore; a
    file changed on disk since it was written is named before orbax reads anything."""
    _, carry, _, _ = run
    checkpoint.save(tmp_path, 0, carry, [])
    plain = config.build("smoke", "valve_pose_a", {k: v for k, v in SETS.items()
                                                   if k != "run.auto_reset"})
    like = jax.eval_shape(lanes_lib.compiled(plain, 4).init,
                          jax.ShapeDtypeStruct((SEEDS, 2), jnp.uint32))
    with pytest.raises(checkpoint.CheckpointError, match="does not restore into this run"):
        checkpoint.restore(tmp_path, like)
    ckpt = tmp_path / "ckpt" / "000000"
    victim = max((p for p in ckpt.rglob("*") if p.is_file() and p.name != checkpoint.FILES),
                 key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[:-1])
    with pytest.raises(checkpoint.CheckpointError, match=f"{victim.name}: changed since"):
        checkpoint.restore(tmp_path, carry)
    victim.unlink()
    with pytest.raises(checkpoint.CheckpointError, match=f"{victim.name}: missing"):
        checkpoint.restore(tmp_path, carry)
    (tmp_path / "ckpt" / "LATEST").write_text("zero")
    with pytest.raises(checkpoint.CheckpointError, match="not a checkpoint number"):
        checkpoint.latest(tmp_path)


@pytest.fixture(scope="module")
def finished(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("auto") / "full"
    return out, train.train(cfg, out, log=lambda *a: None)


def test_train_runs_resumes_and_reports(cfg, finished, tmp_path):
    """`reboot train` with auto-reset: rows at the exact marks (an iteration is exactly
    L x E env steps), a killed run resumes to the uninterrupted run's results."""
    _, full = finished
    assert [r["env_step"] for r in full] == [2 * L * E] * SEEDS + [4 * L * E] * SEEDS
    assert all(r["episodes"] > r["env_step"] // L for r in full)  # drops: more episodes
    out = tmp_path / "cut"
    train.train(cfg, out, log=lambda *a: None, max_chunks=1)
    assert not (out / "DONE").exists()
    resumed = train.train(cfg, out, log=lambda *a: None)
    key = lambda rows: [(r["seed"], r["env_step"], r["success"], r["return"], r["episodes"])
                        for r in rows]
    assert key(resumed) == key(full)


def test_auto_reset_needs_the_oracle():
    with pytest.raises(ValueError, match=r"run.auto_reset=True: allowed False with BC"):
        config.build("smoke", "valve_pose_a", {**SETS, "reset.oracle": False})
    with pytest.raises(ValueError, match=r"run.auto_reset='yes': allowed true or false"):
        config.build("smoke", "valve_pose_a", {**SETS, "run.auto_reset": "yes"})
    assert config.build("smoke", "valve_pose_a", {"run.auto_reset": True}).run_id != \
        config.preset("smoke").run_id


def test_finetune_from_a_run_of_another_loop_config(finished):
    """--finetune-from reads the source in its own shapes: here an auto-reset run with two
    envs a seed into a default run with one (other ring shapes, no carried envs)."""
    src_dir, _ = finished
    sets = {k: v for k, v in SETS.items() if k not in ("run.auto_reset", "run.envs_per_seed")}
    c = lanes_lib.compiled(config.build("smoke", "valve_pose_a", sets), 4)
    carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(SEEDS)))
    tuned = train._finetune(carry, src_dir)
    src = lanes_lib.compiled(config.build("smoke", "valve_pose_a", SETS), 4)
    _, want, _ = checkpoint.restore(src_dir, jax.eval_shape(
        src.init, jax.ShapeDtypeStruct((SEEDS, 2), jnp.uint32)))
    for a, b in zip(jax.tree.leaves(tuned.agent.actor_params),
                    jax.tree.leaves(want.agent.actor_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    one = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(1)))
    with pytest.raises(rundir.RunError, match="it has 2 seeds, this run 1"):
        train._finetune(one, src_dir)


def test_value_check_reads_each_seed_of_the_checkpoint(finished):
    """`reboot value-check` on the finished run: one row per seed, each from its own agent
    (the temperature it reports is the one that seed's checkpoint holds)."""
    import json

    from harness.checks import value as value_check
    out, _ = finished
    report = value_check.check_run(out, episodes=2, horizon=3, log=lambda s: None)
    assert json.loads((out / "value_check.json").read_text()) == report
    c = lanes_lib.compiled(config.build("smoke", "valve_pose_a", SETS), 4)
    _, carry, _ = checkpoint.restore(out, c.init(jax.vmap(jax.random.PRNGKey)(np.arange(SEEDS))))
    alphas = np.exp(np.asarray(carry.agent.log_alpha))
    assert alphas[0] != alphas[1]
    assert [r["seed"] for r in report["per_seed"]] == [0, 1]
    for row, alpha in zip(report["per_seed"], alphas):
        assert row["alpha"] == pytest.approx(float(alpha), rel=1e-6)
        assert 2 <= row["states"] <= 2 * L and row["env_step"] == 4 * L * E
        assert np.isfinite([row["q"], row["return"], row["bias"]]).all()
    assert report["cutoff_weight_max"] == pytest.approx(0.99 ** 4)


def test_pixel_vice_iteration_with_auto_reset_traces():
    """Pixels and VICE rewards with auto-reset and two envs a seed: the carried envs hold
    both cameras' frames, the classifier takes its E steps. Traced only (shapes):
    compiling this program is minutes on a CPU."""
    cfg = config.build("smoke", "valve_pose_a", {"run.seeds": 2, "run.envs_per_seed": 2,
                                                 "run.auto_reset": True})
    p = loop_lib.make_programs(cfg, max(cfg.run.prior_capacity, 4), seed_axis=lanes_lib.SEED_AXIS)
    args = lanes_lib.iteration_inputs(p, cfg)
    carry, s = args[0], cfg.run.image_size
    out, m = jax.eval_shape(jax.vmap(p.iteration, in_axes=lanes_lib.ITERATION_AXES,
                                     axis_name=lanes_lib.SEED_AXIS), *args)
    assert jax.tree.map(lambda a: a.shape, out) == jax.tree.map(lambda a: a.shape, carry)
    assert out.envs["state"].obs["palm"].shape == (2, 2, s, s, 3)
    assert m["vice_accuracy"].shape == (2,) and m["episodes_ended"].shape == (2,)
