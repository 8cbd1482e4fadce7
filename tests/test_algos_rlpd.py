"""RLPD losses against hand-derived numpy values on tiny networks; REDQ subset; config
validation; one update; vmap over seeds and over configs that differ only in scalars."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from algos import rlpd

A, B, UTD, OBS = 2, 8, 2, 3
SPEC = {"state": jax.ShapeDtypeStruct((OBS,), jnp.float32)}
CFG = rlpd.RLPDConfig(hidden=(8, 8), batch_size=B, utd=UTD)


@pytest.fixture(scope="module")
def agent():
    return rlpd.make_rlpd(CFG, SPEC, A)


@pytest.fixture(scope="module")
def states(agent):
    init = jax.jit(agent.init)
    s = init(jax.random.key(0))
    other = init(jax.random.key(1))  # distinct target params, so the target path is checked
    return s.replace(target_critic_params=other.critic_params, log_alpha=jnp.float32(-0.7))


def make_batch(key, lead=()):
    k = jax.random.split(key, 5)
    return {"obs": {"state": jax.random.normal(k[0], lead + (B, OBS))},
            "next_obs": {"state": jax.random.normal(k[1], lead + (B, OBS))},
            "action": jax.random.uniform(k[2], lead + (B, A), minval=-1, maxval=1),
            "reward": jax.random.normal(k[3], lead + (B,)),
            "discount_mask": (jax.random.uniform(k[4], lead + (B,)) > 0.3).astype(jnp.float32)}


# ---------------------------------------------------------------- numpy reference

def np_mlp(p, x, layer_norm):
    for i in range(len(CFG.hidden)):
        x = x @ p[f"Dense_{i}"]["kernel"] + p[f"Dense_{i}"]["bias"]
        if layer_norm:
            ln = p[f"LayerNorm_{i}"]
            mu, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
            x = (x - mu) / np.sqrt(var + 1e-6) * ln["scale"] + ln["bias"]
        x = np.maximum(x, 0)
    return x


def np_qs(cp, feats, action):
    p = jax.tree.map(np.asarray, cp["ensemble"]["VmapQHead_0"])
    out = []
    for i in range(CFG.num_critics):
        pi = jax.tree.map(lambda v: v[i], p)
        h = np_mlp(pi["MLP_0"], np.concatenate([feats, action], -1), True)
        out.append((h @ pi["Dense_0"]["kernel"] + pi["Dense_0"]["bias"])[:, 0])
    return np.stack(out)


def np_policy(ap, feats, eps):
    p = jax.tree.map(np.asarray, ap)
    h = np_mlp(p["MLP_0"], feats, False)
    mean = h @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"]
    log_std = np.clip(h @ p["Dense_1"]["kernel"] + p["Dense_1"]["bias"], -20, 2)
    u = mean + np.exp(log_std) * eps
    a = np.tanh(u)
    logp = (-0.5 * eps**2 - log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - a**2 + 0.0)).sum(-1)
    return a, logp


def f64(x):
    return np.asarray(x, np.float64)


def test_critic_loss_matches_numpy(agent, states):
    s = states
    batch = make_batch(jax.random.key(2))
    eps = jax.random.normal(jax.random.key(3), (B, A)) * 0.5
    subset = jnp.array([3, 7])
    loss, info = jax.jit(agent.losses.critic)(s.critic_params, s.target_critic_params,
                                              s.actor_params, s.log_alpha, batch, eps, subset)
    obs, nobs = f64(batch["obs"]["state"]), f64(batch["next_obs"]["state"])
    na, nlogp = np_policy(jax.tree.map(f64, s.actor_params), nobs, f64(eps))
    nq = np_qs(jax.tree.map(f64, s.target_critic_params), nobs, na)[[3, 7]].min(0)
    y = f64(batch["reward"]) + 0.99 * f64(batch["discount_mask"]) * (nq - np.exp(-0.7) * nlogp)
    qs = np_qs(jax.tree.map(f64, s.critic_params), obs, f64(batch["action"]))
    np.testing.assert_allclose(float(loss), ((qs - y) ** 2).mean(), rtol=1e-4)
    np.testing.assert_allclose(float(info["target_q"]), y.mean(), rtol=1e-4, atol=1e-5)


def test_absorbing_rows_keep_their_reward_and_entropy_bonus_for_ever(agent, states):
    """A drop row flagged absorbing (terminal: mask 0): y = r + gamma (r - alpha log pi(a'|s'))
    / (1 - gamma), the soft value of staying in s' for ever; other rows are unchanged."""
    s = states
    batch = make_batch(jax.random.key(2))
    absorbing = (jnp.arange(B) % 3 == 0).astype(jnp.float32)
    batch = {**batch, "discount_mask": batch["discount_mask"] * (1 - absorbing),
             "absorbing": absorbing}
    eps = jax.random.normal(jax.random.key(3), (B, A)) * 0.5
    subset = jnp.array([3, 7])
    loss, info = jax.jit(agent.losses.critic)(s.critic_params, s.target_critic_params,
                                              s.actor_params, s.log_alpha, batch, eps, subset)
    nobs = f64(batch["next_obs"]["state"])
    na, nlogp = np_policy(jax.tree.map(f64, s.actor_params), nobs, f64(eps))
    nq = np_qs(jax.tree.map(f64, s.target_critic_params), nobs, na)[[3, 7]].min(0)
    r, m, ab = f64(batch["reward"]), f64(batch["discount_mask"]), f64(absorbing)
    bonus = -np.exp(-0.7) * nlogp
    # the for-ever sum written out: r at every step after s', bonus at every step from s'
    stay = sum(0.99 ** k * (r + bonus) for k in range(3000))
    y = r + 0.99 * m * (nq + bonus) + 0.99 * ab * stay
    qs = np_qs(jax.tree.map(f64, s.critic_params), f64(batch["obs"]["state"]),
               f64(batch["action"]))
    np.testing.assert_allclose(float(loss), ((qs - y) ** 2).mean(), rtol=1e-4)
    np.testing.assert_allclose(float(info["target_q"]), y.mean(), rtol=1e-4, atol=1e-4)


def test_actor_and_temperature_loss_match_numpy(agent, states):
    s = states
    obs = make_batch(jax.random.key(4))["obs"]
    eps = jax.random.normal(jax.random.key(5), (B, A)) * 0.5
    loss, info = jax.jit(agent.losses.actor)(s.actor_params, s.critic_params, s.log_alpha,
                                             obs, eps)
    x = f64(obs["state"])
    a, logp = np_policy(jax.tree.map(f64, s.actor_params), x, f64(eps))
    q = np_qs(jax.tree.map(f64, s.critic_params), x, a).mean(0)
    np.testing.assert_allclose(float(loss), (np.exp(-0.7) * logp - q).mean(), rtol=1e-4)
    np.testing.assert_allclose(float(info["entropy"]), -logp.mean(), rtol=1e-4)
    tloss, tinfo = agent.losses.temperature(jnp.float32(-0.7), jnp.float32(0.3))
    np.testing.assert_allclose(float(tloss), np.exp(-0.7) * (0.3 - (-A / 2)), rtol=1e-5)
    # the gradient pushes alpha up when entropy is below target (-|A|/2 = -1)
    g = jax.grad(lambda la: agent.losses.temperature(la, jnp.float32(-3.0))[0])(0.0)
    assert g < 0


def test_redq_subset_without_replacement():
    keys = jax.random.split(jax.random.key(0), 2000)
    idx = np.asarray(jax.vmap(lambda k: rlpd.redq_subset(k, 10, 2))(keys))
    assert idx.shape == (2000, 2) and (idx[:, 0] != idx[:, 1]).all()
    assert set(idx.ravel().tolist()) == set(range(10))
    big = np.asarray(jax.vmap(lambda k: rlpd.redq_subset(k, 10, 10))(keys[:50]))
    assert (np.sort(big, 1) == np.arange(10)).all()


def test_update_changes_params_and_soft_target(agent, states):
    update = jax.jit(agent.update)
    s0 = states.replace(target_critic_params=states.critic_params)
    s1, m = update(s0, make_batch(jax.random.key(6), (UTD,)), jax.random.key(7))
    assert int(s1.step) == 1
    assert all(np.isfinite(float(v)) for v in m.values())
    k0 = np.asarray(s0.critic_params["ensemble"]["VmapQHead_0"]["Dense_0"]["kernel"])
    k1 = np.asarray(s1.critic_params["ensemble"]["VmapQHead_0"]["Dense_0"]["kernel"])
    t1 = np.asarray(s1.target_critic_params["ensemble"]["VmapQHead_0"]["Dense_0"]["kernel"])
    assert not np.allclose(k0, k1)
    # targets move a small step (tau=0.005 per critic step) toward the online params
    assert 0 < np.abs(t1 - k0).max() < 0.05 * np.abs(k1 - k0).max()
    with pytest.raises(AssertionError, match="utd"):
        update(s0, make_batch(jax.random.key(6), (UTD + 1,)), jax.random.key(7))


def test_vmap_over_seeds():
    agent = rlpd.make_rlpd(rlpd.RLPDConfig(hidden=(4,), num_critics=3, batch_size=B, utd=UTD),
                           SPEC, A)  # smaller than CFG: a vmapped compile is the slow part
    init = jax.jit(jax.vmap(agent.init))
    update = jax.jit(jax.vmap(agent.update))
    s = init(jax.random.split(jax.random.key(0), 2))
    batch = jax.vmap(lambda k: make_batch(k, (UTD,)))(jax.random.split(jax.random.key(1), 2))
    s, m = update(s, batch, jax.random.split(jax.random.key(2), 2))
    assert m["critic_loss"].shape == (2,) and np.isfinite(np.asarray(m["critic_loss"])).all()
    assert float(m["critic_loss"][0]) != float(m["critic_loss"][1])


def test_vmap_over_configs_equals_each_config_alone():
    """Two configs that differ in every LANE_FIELDS scalar, as two lanes of one vmapped
    program (`hp` stacked), give what each config's own agent gives unvmapped: the init's
    temperature, and one update's parameters, temperature and metrics."""
    import dataclasses
    base = rlpd.RLPDConfig(hidden=(4,), num_critics=3, batch_size=B, utd=UTD)
    other = dict(actor_lr=1e-3, critic_lr=2e-3, temp_lr=5e-3, discount=0.9, tau=0.05,
                 init_temperature=0.1, target_entropy=-0.3)
    assert set(other) == set(rlpd.LANE_FIELDS)
    agents = [rlpd.make_rlpd(c, SPEC, A) for c in (base, dataclasses.replace(base, **other))]
    lanes = agents[0]
    hp = jax.tree.map(lambda *v: jnp.stack(v), lanes.hparams(), lanes.hparams(other))
    keys = jax.random.split(jax.random.key(0), 2)
    batch = jax.vmap(lambda k: make_batch(k, (UTD,)))(jax.random.split(jax.random.key(1), 2))
    ukeys = jax.random.split(jax.random.key(2), 2)
    s0 = jax.jit(jax.vmap(lanes.init))(keys, hp)
    s1, m1 = jax.jit(jax.vmap(lanes.update))(s0, batch, ukeys, hp)
    for i, ag in enumerate(agents):
        lane = lambda t: jax.tree.map(lambda x: x[i], t)
        alone = jax.jit(ag.init)(keys[i])
        np.testing.assert_allclose(float(s0.log_alpha[i]), float(alone.log_alpha), rtol=1e-6)
        ref, m_ref = jax.jit(ag.update)(alone, lane(batch), ukeys[i])
        for a, b in zip(jax.tree.leaves((lane(s1), lane(m1))), jax.tree.leaves((ref, m_ref))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=1e-6)
    # the two lanes really ran different configs
    assert abs(float(m1["alpha"][0]) - float(m1["alpha"][1])) > 0.5
    assert float(m1["target_q"][0]) != pytest.approx(float(m1["target_q"][1]), rel=1e-3)


def test_lane_hparams_are_validated(agent):
    assert float(agent.hparams()["target_entropy"]) == -A / 2
    assert float(agent.hparams({"discount": 0.5})["discount"]) == 0.5
    with pytest.raises(ValueError, match="discount"):
        agent.hparams({"discount": 1.0})
    with pytest.raises(ValueError, match="hidden"):
        agent.hparams({"hidden": (4,)})


def test_broadcast_ensemble_input_is_the_same_agent(agent, states):
    """`ensemble_input="broadcast"` only changes how the members get their input: the same
    parameter tree (checkpoints interchange) and the same update, to float rounding."""
    import dataclasses
    other = rlpd.make_rlpd(dataclasses.replace(CFG, ensemble_input="broadcast"), SPEC, A)
    fresh = jax.jit(other.init)(jax.random.key(0))
    assert jax.tree.structure(fresh) == jax.tree.structure(states)
    for a, b in zip(jax.tree.leaves(fresh.critic_params),
                    jax.tree.leaves(jax.jit(agent.init)(jax.random.key(0)).critic_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    batch, key = make_batch(jax.random.key(6), (UTD,)), jax.random.key(7)
    (s1, m1), (s2, m2) = (jax.jit(ag.update)(states, batch, key) for ag in (agent, other))
    for a, b in zip(jax.tree.leaves((s1, m1)), jax.tree.leaves((s2, m2))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(s1.critic_params["ensemble"]["VmapQHead_0"]["Dense_0"]
                                      ["kernel"]),
                           np.asarray(states.critic_params["ensemble"]["VmapQHead_0"]["Dense_0"]
                                      ["kernel"]))


@pytest.mark.parametrize("field,value", [("discount", 1.0), ("tau", 0.0), ("num_min", 11),
                                         ("utd", 0), ("actor_lr", -1.0), ("encoder", "vit"),
                                         ("hidden", ()), ("ensemble_input", "copied")])
def test_config_validation(field, value):
    with pytest.raises(ValueError, match=field):
        rlpd.RLPDConfig(**{field: value})
