"""run.lanes: configs that differ only in agent (or classifier) scalars, as lanes of one
training program.

CPU budget: one compiled training iteration (state, ground truth, smoke sizes); the rest is
config and bookkeeping. That each lane's update is its own config's update, number for
number, is tests/test_algos_rlpd.py::test_vmap_over_configs_equals_each_config_alone."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness import checkpoint, cli, config, lanes as lanes_lib

SETS = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True,
        "run.seeds": 1}
# two lanes of one config and a third of another, all from seed 0
LANES = {"agent.discount": [0.5, 0.5, 0.99]}


@pytest.fixture(scope="module")
def cfg():
    return config.build("smoke", "valve_pose_a", {**SETS, "run.lanes": LANES})


def test_lanes_are_the_grid_with_shared_seeds():
    cfg = config.build("smoke", "valve_pose_a", {
        **SETS, "run.seeds": 2, "run.lanes": {"agent.init_temperature": [1.0, 0.1],
                                              "agent.tau": [0.005, 0.01, 0.02]}})
    arms = config.lane_arms(cfg)
    assert arms[:2] == [{"agent": {"init_temperature": 1.0, "tau": 0.005}},
                        {"agent": {"init_temperature": 1.0, "tau": 0.01}}] and len(arms) == 6
    assert config.lane_count(cfg) == 12
    ln = lanes_lib.of(cfg)
    assert list(ln.seeds) == [0, 1] * 6  # every arm runs the same seeds (paired)
    np.testing.assert_array_equal(np.asarray(ln.keys[0]), np.asarray(ln.keys[2]))
    hp = jax.tree.map(np.asarray, ln.hp["agent"])
    np.testing.assert_allclose(hp["tau"], np.repeat([0.005, 0.01, 0.02] * 2, 2), rtol=1e-6)
    np.testing.assert_allclose(hp["init_temperature"], [1.0] * 6 + [0.1] * 6, rtol=1e-6)
    np.testing.assert_allclose(hp["discount"], 0.99, rtol=1e-6)  # the config's own
    assert "vice" not in ln.hp  # run.lanes names no classifier field
    assert ln.label[2] == "init_temperature=1,tau=0.01"
    names = lanes_lib.arm_names(2, 0, True, False, ln.label)
    assert names[2] == "prior[init_temperature=1,tau=0.01]"
    assert lanes_lib.arm_base(names[2]) == "prior"


def test_lanes_config_round_trips(cfg):
    """YAML round trip; a lanes run is another run id. (Runs without lanes keep their ids:
    test_seed_groups.py pins them.)"""
    assert config.from_dict(cfg.to_dict()) == cfg
    assert config.build("smoke", "valve_pose_a", SETS).run_id != cfg.run_id


@pytest.mark.parametrize("lanes,match", [
    ({"agent.hidden": [8]}, "run.lanes"), ({"agent.discount": [1.5]}, "discount"),
    ({"agent.tau": []}, "run.lanes"), ({"run.seeds": [2]}, "run.lanes"),
    ({"agent.tau": ["x"]}, "run.lanes"), ({"vice.lr": [0.1]}, "ground_truth"),
    ({"vice.mixup_alpha": [0.5]}, "run.lanes")])
def test_bad_lanes_are_refused(lanes, match):
    with pytest.raises(ValueError, match=match):
        config.build("smoke", "valve_pose_a", {**SETS, "run.lanes": lanes})


def test_cli_lanes_flag(tmp_path, capsys):
    assert cli._lanes(["agent.init_temperature=1,0.1"]) == {
        "agent.init_temperature": [1.0, 0.1]}
    out = tmp_path / "run"
    for bad, said in (("agent.tau=0.1,x", "--lanes"), ("agent.hidden=8", "run.lanes")):
        code = cli.main(["train", "--task", "valve_pose_a", "--preset", "smoke", "--out",
                         str(out), "--lanes", bad])
        assert code == 2 and said in capsys.readouterr().err
    assert not out.exists()  # refused before anything was written


@pytest.fixture(scope="module")
def run(cfg):
    """Warm-up, then one learning iteration of the three lanes."""
    c = lanes_lib.compiled(cfg, 4)
    carry0 = lanes_lib.initial_carry(c, cfg)
    prior = c.programs.prior.init()
    n = 3
    yes, never = jnp.zeros((n,), jnp.int32), jnp.full((n,), 2**30, jnp.int32)  # prior source 0
    warm, _ = c.iteration(jax.tree.map(jnp.copy, carry0), prior, {}, jnp.asarray(False), {},
                          yes, never)
    warm_copy = jax.tree.map(jnp.copy, warm)
    learnt, m = c.iteration(warm, prior, {}, jnp.asarray(True), {}, yes, never)
    return carry0, warm_copy, learnt, m


def test_each_lane_learns_with_its_own_scalars(run):
    carry0, warm, learnt, _ = run
    np.testing.assert_allclose(np.asarray(carry0.hp["agent"]["discount"]), [0.5, 0.5, 0.99],
                               rtol=1e-6)
    # same seed: the same networks and the same warm-up data in every lane
    leaves = lambda t: [np.asarray(x) for x in jax.tree.leaves(t)]
    for tree in (carry0.agent, warm.online):
        for x in leaves(tree):
            np.testing.assert_array_equal(x[0], x[2])
    # one learning iteration: lanes 0 and 1 (one config) agree, lane 2 (gamma 0.99) not
    cp = leaves(learnt.agent.critic_params)
    before = leaves(warm.agent.critic_params)
    for x, x0 in zip(cp, before):
        np.testing.assert_allclose(x[0], x[1], rtol=1e-5, atol=1e-6)
    moved = max(float(np.abs(x[0] - x0[0]).max()) for x, x0 in zip(cp, before))
    apart = max(float(np.abs(x[0] - x[2]).max()) for x in cp)
    assert moved > 1e-3 and apart > 0.05 * moved, (moved, apart)


def test_lanes_carry_survives_a_checkpoint(run, tmp_path):
    _, _, learnt, _ = run
    checkpoint.save(tmp_path, 0, learnt, [])
    _, back, _ = checkpoint.restore(tmp_path, learnt)
    np.testing.assert_array_equal(np.asarray(back.hp["agent"]["discount"]),
                                  np.asarray(learnt.hp["agent"]["discount"]))
    same = jax.tree.map(lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), learnt, back)
    assert all(jax.tree.leaves(same))
