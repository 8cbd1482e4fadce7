"""BC reset pipeline: demos -> BC -> pick-up + scripted roll -> in-hand start.

CPU budget: one MJX program is compiled (module fixture `program`: the reset with the BC
branch, vmapped over starts) and serves the scripted-expert reset, the demos the BC test
trains on, and both p_multi extremes; everything else is small flax/numpy work.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from algos.bc import BCConfig, make_bc, train
from envs import demos as demos_lib
from harness.loop import resets

STARTS = 4
PICKUP, ROLL = 70, 20
CFG = BCConfig(lr=1e-3, batch_size=128, steps=400, hidden=(128, 128))


@pytest.fixture(scope="module")
def world():
    inhand = envs.make("valve_pose_a")
    pickup = envs.make("pickup_valve", privileged=True)
    raw = {k: jax.ShapeDtypeStruct(tuple(v), jnp.float32)
           for k, v in pickup.observation_size.items()}
    spec = jax.eval_shape(lambda o: demos_lib.policy_obs(o, 0), raw)
    bc = make_bc(CFG, spec, pickup.action_size)
    prog = resets.make_reset_program(inhand, pickup, bc, PICKUP, ROLL)
    run = jax.jit(jax.vmap(prog, in_axes=(0, None, None, None)))
    keys = jax.random.split(jax.random.PRNGKey(0), STARTS)
    params = bc.init(jax.random.PRNGKey(1)).params
    expert_out = run(keys, params, params, jnp.array([0.0, 0.0, 1.0]))
    return dict(inhand=inhand, pickup=pickup, bc=bc, run=run, keys=keys,
                expert=expert_out)


@pytest.fixture(scope="module")
def demos(world):
    obs, actions, success = jax.tree.map(lambda x: x[:, :PICKUP].swapaxes(0, 1),
                                         world["expert"][1])
    o, a, s = demos_lib.select_successes(obs, actions, success, STARTS)
    meta = {"version": demos_lib.FORMAT_VERSION, "pixels": False, "privileged": True,
            "image_size": 64, "steps": PICKUP, "objects": {"valve": len(a)}}
    return {"meta": meta, "objects": {"valve": {"obs": o, "actions": a, "success": s,
                                                "object_id": 0}}}


def test_expert_roll_reset_puts_object_in_palm(world):
    """The scripted expert + grip-and-roll leaves the object resting in the palm (MJX)."""
    inhand, state = world["inhand"], world["expert"][0]
    ok = np.asarray(resets.in_palm_at_rest(inhand, state))
    assert ok.mean() >= 0.75, ok
    q = np.asarray(state.pipeline_state.qpos)
    roll = q[:, inhand.mj_model.jnt_qposadr[inhand.mj_model.joint("wrist_roll").id]]
    assert np.all(np.abs(roll - math.pi) < 0.1), roll  # palm up
    # the pick-up itself succeeded before the roll
    assert np.asarray(world["expert"][1][2])[:, PICKUP - 1].mean() >= 0.75


def test_state_from_data_is_an_inhand_start(world):
    """Same pytree and shapes as the in-hand env's own (oracle) reset, t = 0."""
    inhand, state = world["inhand"], world["expert"][0]
    oracle = jax.eval_shape(inhand.reset, jax.random.PRNGKey(0))
    one = jax.tree.map(lambda x: x[0], state)
    assert jax.tree.structure(one) == jax.tree.structure(oracle)
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(oracle)):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert one.obs["state"].shape == (inhand.observation_size["state"][0],)
    assert np.all(np.asarray(state.info["t"]) == 0)
    assert np.all(np.asarray(state.info["prev_action"]) == 0)
    wrist = np.asarray(state.pipeline_state.ctrl)[:, :4]
    np.testing.assert_allclose(wrist, [[0, 0, inhand.config.palm_height, math.pi]] * STARTS,
                               atol=1e-5)


def test_state_from_data_rejects_other_models(world):
    inhand = world["inhand"]
    other = envs.make("pickup_tpipe")  # different object: qpos has the same size, but...
    data = jax.tree.map(lambda x: x[0], world["expert"][0].pipeline_state)
    with pytest.raises(ValueError):
        resets.make_bc_reset(inhand, other, None, None, world["bc"])
    bad = data.replace(qpos=data.qpos[:-1])
    with pytest.raises(ValueError):
        inhand.state_from_data(bad, jax.random.PRNGKey(0))


def test_policy_obs_cuts_the_previous_action(world):
    """The BC view drops exactly the previous-action block of obs["state"] (the env's layout)
    and adds the clock."""
    pickup = world["pickup"]
    action = jnp.linspace(-0.9, 0.9, 19)
    obs = pickup._obs(pickup._data0, action)  # the env's observation for a known action
    state = np.asarray(obs["state"])
    np.testing.assert_array_equal(state[demos_lib.PREV_ACTION], np.asarray(action))
    view = demos_lib.policy_obs(obs, 7)
    np.testing.assert_array_equal(np.asarray(view["state"]),
                                  np.concatenate([state[:21], state[40:]]))
    assert abs(float(view["phase"][0]) - 7 / demos_lib.PHASE_HORIZON) < 1e-6


def test_demo_save_load_round_trip(demos, tmp_path):
    path = tmp_path / "demos.npz"
    demos_lib.save(path, demos)
    back = demos_lib.load(path)
    assert back["meta"] == demos["meta"]
    a, b = demos["objects"]["valve"], back["objects"]["valve"]
    assert b["object_id"] == 0
    for k in a["obs"]:
        np.testing.assert_array_equal(a["obs"][k], b["obs"][k])
    np.testing.assert_array_equal(a["actions"], b["actions"])
    np.testing.assert_array_equal(a["success"], b["success"])
    n = len(a["actions"])
    assert a["actions"].shape == (n, PICKUP, 19) and a["obs"]["phase"].shape[:2] == (n, PICKUP)
    assert a["success"][:, -1].all()  # only successful episodes are kept
    flat = demos_lib.flatten(back)
    assert flat["action"].shape == (n * PICKUP, 19)
    np.testing.assert_allclose(flat["obs"]["phase"][:PICKUP, 0],
                               np.arange(PICKUP) / demos_lib.PHASE_HORIZON, atol=1e-6)
    bad = dict(demos, meta={**demos["meta"], "version": 999})
    demos_lib.save(path, bad)
    with pytest.raises(ValueError):
        demos_lib.load(path)


def test_bc_learns_demo_actions(world, demos):
    """Loss falls and the policy reproduces the expert on its training data, far better than
    the best constant action (what a BC that ignores its inputs converges to)."""
    bc = world["bc"]
    ds = jax.device_put(demos_lib.flatten(demos))
    state = bc.init(jax.random.PRNGKey(2), ds)
    state, metrics = train(bc, state, ds, jax.random.PRNGKey(3))
    loss = np.asarray(metrics["bc_loss"])
    assert loss.shape == (CFG.steps,) and np.all(np.isfinite(loss))
    assert loss[-20:].mean() < 0.2 * loss[:5].mean(), (loss[:5], loss[-20:])
    pred = np.asarray(bc.act(state.params, ds["obs"]))
    act = np.asarray(ds["action"])
    mse = np.mean((pred - act) ** 2)
    const = np.mean((act - act.mean(0)) ** 2)
    print(f"BC mse {mse:.4f}, constant-action mse {const:.4f}, loss {loss[:5].mean():.3f} -> "
          f"{loss[-20:].mean():.4f}")
    assert mse < 0.1 * const, (mse, const)
    assert np.abs(pred).max() < 1.0


def _constant_policy(bc, params, value):
    """Params whose policy outputs tanh(value) whatever it sees (head kernel zeroed)."""
    head = params["net"]["head"]
    head = {"kernel": jnp.zeros_like(head["kernel"]),
            "bias": jnp.full_like(head["bias"], value)}
    return {**params, "net": {**params["net"], "head": head}}


def test_bc_reset_chooses_the_intended_policy(world):
    """p_multi = 1 runs the multi-object params, p_multi = 0 the single-object ones; the
    finger targets the pick-up ends with are held through the roll, so they show which."""
    bc, run, keys, inhand = world["bc"], world["run"], world["keys"], world["inhand"]
    base = bc.init(jax.random.PRNGKey(4)).params
    closed, opened = _constant_policy(bc, base, 3.0), _constant_policy(bc, base, -3.0)
    fq = inhand.mj_model.jnt_qposadr[[inhand.mj_model.joint(f"{f}_flex1").id
                                      for f in ("index", "middle", "ring")]]
    flex = {}
    for p_multi in (1.0, 0.0):  # the weights make_bc_reset passes
        w = jnp.array([p_multi, 1.0 - p_multi, 0.0])
        state, traj = run(keys, closed, opened, w)
        assert np.all(np.asarray(state.info["t"]) == 0)
        flex[p_multi] = np.asarray(state.pipeline_state.qpos)[:, fq]
        fingers = np.asarray(traj[1])[:, PICKUP - 1, 3:]
        assert np.allclose(fingers, np.tanh(3.0) * (1 if p_multi else -1), atol=1e-5)
    assert flex[1.0].min() > 1.2 and flex[0.0].max() < 0.3, flex
    reset_fn, steps = resets.make_bc_reset(inhand, world["pickup"], closed, opened, bc)
    assert steps == PICKUP + ROLL
    out = jax.eval_shape(reset_fn, keys[0])
    assert out.obs["state"].shape == (inhand.observation_size["state"][0],)


def test_evaluate_resets_scores_the_same_starts(world, demos):
    """Appendix F's table (what `reboot bench resets` reports): every mode has a rate, and
    its expert columns equal the expert outcome computed directly on the same starts (seed
    -1 draws world's keys; the program is the world's, so it loads from the cache)."""
    lines = []
    table = resets.evaluate_resets(demos, CFG, starts=STARTS, seed=-1, chunk=STARTS,
                                   pickup_steps=PICKUP, roll_steps=ROLL, log=lines.append)
    assert list(table) == ["valve"]
    row = table["valve"]
    assert set(row) == {"bc", "bc_multi", "bc_single", "expert", "pickup_expert"}
    assert all(0.0 <= rate <= 1.0 for rate in row.values())
    inhand, (state, traj) = world["inhand"], world["expert"]
    assert row["expert"] == float(np.asarray(resets.in_palm_at_rest(inhand, state)).mean())
    assert row["pickup_expert"] == float((np.asarray(traj[2])[:, PICKUP - 1] > 0.5).mean())
    assert len(lines) == 2 and "multi-object BC" in lines[0] and lines[1].startswith("valve")


def test_choose_policy_frequencies():
    keys = jax.random.split(jax.random.PRNGKey(5), 20_000)
    pick = lambda w: np.asarray(jax.vmap(lambda k: resets.choose_policy(k, w))(keys))
    c = pick(jnp.array([0.8, 0.2, 0.0]))
    assert abs((c == 0).mean() - 0.8) < 0.015 and set(np.unique(c)) <= {0, 1}
    assert np.all(pick(jnp.array([1.0, 0.0, 0.0])) == 0)
    assert np.all(pick(jnp.array([0.0, 1.0, 0.0])) == 1)


def test_bc_with_cameras_trains():
    """Pixel BC (conv encoder per camera, DrQ shifts): shapes, a finite falling loss."""
    s = 16  # tiny images: this checks the wiring, not vision
    spec = {"state": jax.ShapeDtypeStruct((8,), jnp.float32),
            "overhead": jax.ShapeDtypeStruct((s, s, 3), jnp.uint8),
            "palm": jax.ShapeDtypeStruct((s, s, 3), jnp.uint8)}
    cfg = BCConfig(lr=1e-3, batch_size=8, steps=30, hidden=(32,),
                   encoder_kwargs=(("features", (8,)), ("strides", (2,)),
                                   ("num_spatial", 2), ("latent", 8)))
    bc = make_bc(cfg, spec, 19)
    assert bc.cameras == ("overhead", "palm")
    rng = np.random.default_rng(0)
    m = 64
    img = rng.integers(0, 255, (m, s, s, 3), dtype=np.uint8)
    ds = {"obs": {"state": rng.normal(size=(m, 8)).astype(np.float32), "overhead": img,
                  "palm": img[::-1]},
          "action": np.tanh(rng.normal(size=(m, 19))).astype(np.float32)}
    state = jax.jit(bc.init)(jax.random.PRNGKey(0), ds)
    state, metrics = train(bc, state, ds, jax.random.PRNGKey(1))
    loss = np.asarray(metrics["bc_loss"])
    assert np.all(np.isfinite(loss)) and loss[-10:].mean() < loss[:5].mean()
    assert bc.act(state.params, jax.tree.map(lambda x: x[:3], ds["obs"])).shape == (3, 19)


def test_bc_config_validation():
    with pytest.raises(ValueError, match="lr"):
        BCConfig(lr=0.0)
    with pytest.raises(ValueError, match="encoder"):
        BCConfig(encoder="resnet")


@pytest.mark.slow
def test_collect_runs_the_expert():
    """envs.demos.collect end to end (its own MJX compile: slow on a CPU)."""
    d = demos_lib.collect({"valve": 3}, pixels=False, seed=0)
    v = d["objects"]["valve"]
    assert d["meta"]["privileged"] and not d["meta"]["pixels"]
    assert v["actions"].shape == (3, demos_lib.PHASE_HORIZON, 19) and v["success"][:, -1].all()
    assert v["obs"]["state"].shape[:2] == (3, demos_lib.PHASE_HORIZON)


def test_roll_in_c_mujoco_matches_the_design():
    """C MuJoCo reference of the grip-and-roll after the expert's pick-up (the tuning harness
    of the schedule): the object ends resting in the palm, palm up."""
    import functools

    import mujoco

    from envs import expert, scene
    from envs.env import PICKUP_START_FINGERS, PICKUP_START_WRIST
    from envs.rewards import IN_PALM_XY, IN_PALM_Z, REST_SPEED

    m = scene.load_model("valve")
    obj, palm, site = m.body("object").id, m.body("palm").id, m.site("palm_center").id
    lo, hi = m.actuator_ctrlrange[4:, 0], m.actuator_ctrlrange[4:, 1]
    policy = jax.jit(functools.partial(expert.pickup_action, "valve"))
    for seed in range(1):
        d = mujoco.MjData(m)
        xy, quat = expert.random_start(seed)
        d.qpos[0:4] = [*PICKUP_START_WRIST, 0.0]
        d.qpos[4:20] = PICKUP_START_FINGERS * 4
        d.qpos[20:27] = [*xy, scene.OBJECT_SPECS["valve"].rest_height + 0.001, *quat]
        d.ctrl[:] = d.qpos[:20]
        for t in range(PICKUP):
            a = np.asarray(policy(np.int32(t), d.xpos[obj].copy(), d.xquat[obj].copy(),
                                  d.ctrl[0:3].copy()))
            d.ctrl[0:3] = np.clip(d.ctrl[0:3] + expert.WRIST_STEP * a[:3], [-0.2, -0.2, 0.02],
                                  [0.2, 0.2, 0.4])
            d.ctrl[4:] = lo + 0.5 * (a[3:] + 1.0) * (hi - lo)
            for _ in range(10):
                mujoco.mj_step(m, d)
        resets.roll_in_mujoco(m, d, 0.25, ROLL)
        r = d.xmat[palm].reshape(3, 3).T @ (d.xipos[obj] - d.site_xpos[site])
        assert abs(r[0]) < IN_PALM_XY[0] and abs(r[1]) < IN_PALM_XY[1], r
        assert IN_PALM_Z[0] < -r[2] < IN_PALM_Z[1], r
        assert np.linalg.norm(d.qvel[20:23]) < REST_SPEED and abs(d.qpos[3] - math.pi) < 0.1
