"""VICE: loss pieces against hand-derived values, the float towers against their uint8
encoders, a behavioural learning test (red goals vs blue replay) that a label swap must fail,
reward as log p, determinism, vmap over seeds, config validation."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from algos import vice
from algos.mobilenet import MobileNetEncoder
from algos.conv import ConvEncoder
from algos.encoders import ENCODERS

H = W = 32
B = 8
ENC = (("features", (8, 8)), ("strides", (2, 1)), ("num_spatial", 4), ("latent", 64))
SPEC = {"overhead": jax.ShapeDtypeStruct((H, W, 3), jnp.uint8),
        "palm": jax.ShapeDtypeStruct((H, W, 3), jnp.uint8),
        "state": jax.ShapeDtypeStruct((5,), jnp.float32)}
# Paper regularisers as they are (mixup 1, smoothing 0.2, penalty 10, dropout 0.5 / 0.1, shifts);
# a small tower and lr 1e-3 instead of 3e-4 so that 200 updates suffice on a CPU (under the
# weight-10 penalty, 3e-4 separates the classes within 200 steps but widens the gap slowly).
CFG = vice.VICEConfig(batch_size=B, hidden=(64, 64), encoder_kwargs=ENC, lr=1e-3)
CAMS = ("overhead", "palm")


def images(seed, n, colour):
    """`n` noisy uint8 images per camera around an RGB colour (numpy: no compiles)."""
    rng = np.random.default_rng(seed)
    return {c: np.clip(np.asarray(colour, np.float32) + 40.0 * rng.standard_normal((n, H, W, 3)),
                       0, 255).astype(np.uint8) for c in CAMS}


def red(seed, n):
    return images(seed, n, (200, 40, 40))


def blue(seed, n):
    return images(seed, n, (40, 40, 200))


@pytest.fixture(scope="module")
def agent():
    return vice.make_vice(CFG, SPEC)


@pytest.fixture(scope="module")
def vm(agent):
    """Everything vmapped over a leading lane axis and jitted once: compiling the update
    (double backprop through the convs) is the expensive part on a CPU, so every test of
    the CFG agent shares this one compiled update."""
    return SimpleNamespace(
        init=jax.jit(jax.vmap(agent.init)), update=jax.jit(jax.vmap(agent.update)),
        reward=jax.jit(jax.vmap(agent.reward, in_axes=(0, None))),
        logits=jax.jit(jax.vmap(agent.logits, in_axes=(0, None))))


SEEDS = jax.random.split(jax.random.key(0), 2)  # the two lanes' init keys


def lanes(*xs):
    """Stack per-lane pytrees on a new leading axis."""
    return jax.tree.map(lambda *v: np.stack(v), *xs)


# ---------------------------------------------------------------- loss pieces, by hand

def test_label_smoothing_formula():
    out = vice.smooth_labels(jnp.array([1.0, 0.0, 0.5]), 0.2)
    np.testing.assert_allclose(out, [0.9, 0.1, 0.5], atol=1e-7)
    np.testing.assert_allclose(vice.smooth_labels(jnp.array([1.0, 0.0]), 0.0), [1.0, 0.0])


def test_bce_on_known_logits():
    z = jnp.array([0.0, 2.0, -1.0])
    t = jnp.array([0.9, 0.1, 0.5])
    # -[t log s(z) + (1 - t) log s(-z)] = log(1 + e^z) - t z
    expect = np.mean([math.log(2.0), math.log(1 + math.e**2) - 0.2,
                      math.log(1 + math.e**-1) + 0.5])
    np.testing.assert_allclose(vice.bce_with_logits(z, t), expect, rtol=1e-6)
    # smoothed targets bound the loss away from 0 even for a confident correct logit
    assert float(vice.bce_with_logits(jnp.array([20.0]), jnp.array([0.9]))) > 1.0


def test_mixup_arithmetic():
    lam = jnp.array([0.25, 1.0, 0.5])
    perm = jnp.array([2, 0, 1])
    x = {"a": jnp.array([[0.0, 4.0], [8.0, 8.0], [4.0, 0.0]]),
         "b": jnp.array([[[1.0]], [[0.0]], [[0.0]]])}
    y = jnp.array([1.0, 0.0, 0.0])
    xm, ym = vice.mixup(lam, perm, x, y)
    # sample 0: 0.25 * x0 + 0.75 * x2; sample 1: x1; sample 2: 0.5 * x2 + 0.5 * x1
    np.testing.assert_allclose(xm["a"], [[3.0, 1.0], [8.0, 8.0], [6.0, 4.0]])
    np.testing.assert_allclose(xm["b"][:, 0, 0], [0.25, 0.0, 0.0])
    np.testing.assert_allclose(ym, [0.25, 0.0, 0.0])
    # smoothing is affine with weights summing to 1: it commutes with mixup
    _, ym_s = vice.mixup(lam, perm, x, vice.smooth_labels(y, 0.2))
    np.testing.assert_allclose(ym_s, vice.smooth_labels(ym, 0.2), atol=1e-7)


def test_gradient_penalty_linear_closed_form():
    # f(x)_i = <w_a, a_i> + <w_b, b_i> + 3: grad_i = (w_a, w_b), ||.||^2 = 5 + 4 = 9
    wa, wb = jnp.array([1.0, 2.0]), jnp.array([[2.0, 0.0], [0.0, 0.0]])
    x = {"a": jax.random.normal(jax.random.key(0), (4, 2)),
         "b": jax.random.normal(jax.random.key(1), (4, 2, 2))}

    def f(inp):
        return inp["a"] @ wa + jnp.einsum("nij,ij->n", inp["b"], wb) + 3.0

    out, gp, norms = vice.gradient_penalty(f, x)
    np.testing.assert_allclose(out, f(x), rtol=1e-6)
    np.testing.assert_allclose(norms, 3.0, rtol=1e-6)
    np.testing.assert_allclose(gp, (3.0 - 1.0) ** 2, rtol=1e-6)


def test_gradient_penalty_is_per_sample():
    # f(x)_i = ||x_i||^2 / 2: grad_i = x_i, so the norms are the samples' own norms
    x = {"a": jnp.array([[3.0, 4.0], [0.0, 1.0], [0.6, 0.8]])}
    _, gp, norms = vice.gradient_penalty(lambda inp: 0.5 * jnp.sum(inp["a"] ** 2, -1), x)
    np.testing.assert_allclose(norms, [5.0, 1.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(gp, (16.0 + 0 + 0) / 3, rtol=1e-6)


def test_float_tower_matches_conv_encoder(vm):
    kw = dict(ENC)
    img = np.random.default_rng(0).integers(0, 256, (2, H, W, 3), dtype=np.uint8)
    # the classifier's own tower parameters (one init compile for the whole file)
    params = {"params": jax.tree.map(lambda x: x[0], vm.init(SEEDS).params["enc_palm"])}
    ref = jax.jit(ConvEncoder(**kw).apply)(params, img)
    out = jax.jit(vice.FloatConvEncoder(**kw).apply)(params, img.astype(jnp.float32) / 255.0)
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-6)


def test_float_mobilenet_matches_mobilenet_encoder():
    assert set(vice.VICE_ENCODERS) == set(ENCODERS)  # every RL encoder has a float twin
    kw = {"num_spatial": 2, "latent": 8}
    img = np.random.default_rng(1).integers(0, 256, (2, H, W, 3), dtype=np.uint8)
    params = jax.jit(MobileNetEncoder(**kw).init)(jax.random.key(0), img)
    ref = jax.jit(MobileNetEncoder(**kw).apply)(params, img)
    out = jax.jit(vice.FloatMobileNetEncoder(**kw).apply)(params, img.astype(np.float32) / 255)
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-5)


def test_update_loss_labels(vm):
    """With mixup, smoothing, penalty, dropout and augmentation off, bce is the plain BCE of
    the state's own logits with goals labelled 1 and replay 0 (the penalty's weighting is
    checked on the training run)."""
    cfg = dataclasses.replace(CFG, mixup_alpha=0.0, label_smoothing=0.0, feature_dropout=0.0,
                              head_dropout=0.0, augment=False, grad_penalty=0.0)
    ag = vice.make_vice(cfg, SPEC)
    # same architecture and optimiser as CFG, so a CFG state fits (saves an init compile)
    s = jax.tree.map(lambda x: x[0], vm.init(SEEDS))
    g, n = red(1, B), blue(2, B)
    _, m = jax.jit(ag.update)(s, g, n, jax.random.key(3))
    logits = jax.jit(ag.logits)
    zg, zn = np.asarray(logits(s, g), np.float64), np.asarray(logits(s, n), np.float64)
    softplus = lambda v: np.logaddexp(0.0, v)  # noqa: E731
    expect = 0.5 * (np.mean(softplus(-zg)) + np.mean(softplus(zn)))
    np.testing.assert_allclose(m["bce"], expect, rtol=1e-5)
    np.testing.assert_allclose(m["loss"], m["bce"], rtol=1e-6)
    np.testing.assert_allclose(m["p_goal_pos"], np.mean(1 / (1 + np.exp(-zg))), rtol=1e-5)
    np.testing.assert_allclose(m["accuracy"], (np.sum(zg > 0) + np.sum(zn <= 0)) / (2 * B))


# ---------------------------------------------------------------- learning

STEPS = 200


def passes(vm, states, seed):
    """Per lane: accuracy on fresh red goals vs blue negatives > 0.95 and a reward gap
    mean r(goal) - mean r(negative) > 1 nat.

    An untrained classifier sits near 0.5 / 0 here and a label-swapped one near 0 / below
    -1; with label smoothing 0.2 a perfect classifier reaches about log 0.9 - log 0.1 = 2.2."""
    g, n = red(seed, 64), blue(seed + 1, 64)
    acc = 0.5 * (np.mean(vm.logits(states, g) > 0, -1) + np.mean(vm.logits(states, n) <= 0, -1))
    gap = np.mean(vm.reward(states, g), -1) - np.mean(vm.reward(states, n), -1)
    return (acc > 0.95) & (gap > 1.0), acc, gap


@pytest.fixture(scope="module")
def runs(vm):
    """Two lanes trained side by side for STEPS updates on minibatches drawn with replacement
    from fixed pools: lane 0 with red goals vs blue replay, lane 1 with the labels swapped
    (blue "goals", red "replay") -- the broken classifier the test must reject."""
    s0 = vm.init(SEEDS)
    reds, blues = red(1, 32), blue(2, 256)
    rng = np.random.default_rng(3)

    def pick(pool):
        return {c: v[rng.integers(0, len(v), B)] for c, v in pool.items()}

    state, hist = s0, []
    for k in jax.random.split(jax.random.key(3), STEPS):
        goal = lanes(pick(reds), pick(blues))
        neg = lanes(pick(blues), pick(reds))
        state, m = vm.update(state, goal, neg, jax.random.split(k, 2))
        hist.append(m)
    return s0, state, jax.tree.map(lambda *v: np.stack(v), *hist)  # metrics [STEPS, lane]


def test_learns_red_goals_from_blue_replay(vm, runs):
    s0, trained, m = runs
    ok, acc, gap = passes(vm, trained, 100)
    print("trained lanes: accuracy", acc, "reward gap", gap)
    assert ok[0], (acc[0], gap[0])
    assert not np.any(np.isnan(m["loss"]))
    np.testing.assert_allclose(m["loss"], m["bce"] + 10.0 * m["grad_penalty"], rtol=1e-5)
    assert m["grad_penalty"].min() > 0  # the penalty is live (norms are not pinned at 1)
    assert m["accuracy"][-20:, 0].mean() > 0.95
    assert m["p_goal_pos"][-20:, 0].mean() > m["p_goal_neg"][-20:, 0].mean() + 0.3
    # the threshold is meaningful: neither an untrained nor a label-swapped classifier passes
    ok0, acc0, gap0 = passes(vm, s0, 100)
    assert not ok0.any(), (acc0, gap0)
    assert not ok[1] and acc[1] < 0.1 and gap[1] < -0.5, (acc[1], gap[1])


# ---------------------------------------------------------------- reward, determinism, vmap

def test_reward_is_log_p_and_ignores_state(vm, runs):
    _, trained, _ = runs
    # batch 64 like `passes`, so the camera-only calls reuse its compiled functions
    obs = {**red(5, 64), "state": np.ones((64, 5), np.float32)}
    obs["overhead"][:32] = blue(6, 32)["overhead"]
    r, z = vm.reward(trained, obs), vm.logits(trained, obs)
    assert r.shape == (2, 64) and bool(jnp.all(r <= 0))
    np.testing.assert_allclose(r, jax.nn.log_sigmoid(z), rtol=1e-6)
    np.testing.assert_array_equal(r, vm.reward(trained, obs))  # no dropout, no shifts
    np.testing.assert_array_equal(r, vm.reward(trained, {c: obs[c] for c in CAMS}))
    big = trained.replace(params=jax.tree.map(lambda p: 50.0 * p, trained.params))
    rb = vm.reward(big, obs)
    assert bool(jnp.all(rb <= 0)) and bool(jnp.all(jnp.isfinite(rb)))


def batch2(seed):
    g, n = red(seed, B), blue(seed + 1, B)
    return lanes(g, g), lanes(n, n)


def test_update_deterministic_given_key(vm, runs):
    s0 = runs[0]
    g, n = batch2(10)
    keys = jax.random.split(jax.random.key(3), 2)
    s1, m1 = vm.update(s0, g, n, keys)
    s2, m2 = vm.update(s0, g, n, keys)
    jax.tree.map(np.testing.assert_array_equal, (s1, m1), (s2, m2))
    s3, _ = vm.update(s0, g, n, jax.random.split(jax.random.key(4), 2))
    assert not np.array_equal(s1.params["Dense_0"]["kernel"], s3.params["Dense_0"]["kernel"])
    assert s1.step.tolist() == [1, 1]
    assert set(m1) >= {"loss", "bce", "grad_penalty", "accuracy", "p_goal_pos", "p_goal_neg"}


def test_vmap_over_seeds(vm, runs):
    s0 = runs[0]  # jax.vmap(init) over 2 keys
    assert s0.step.shape == (2,)
    assert not np.allclose(s0.params["Dense_0"]["kernel"][0], s0.params["Dense_0"]["kernel"][1])
    g, n = batch2(10)
    keys = jax.random.split(jax.random.key(3), 2)
    out, m = vm.update(s0, g, n, keys)
    assert m["loss"].shape == (2,) and np.all(np.isfinite(m["loss"]))
    k = out.params["Dense_0"]["kernel"]
    assert not np.allclose(k[0], k[1])
    # lanes are independent: replacing lane 1's seed leaves lane 0's result untouched
    other = vm.init(jax.random.split(jax.random.key(9), 2))
    mixed = jax.tree.map(lambda a, b: a.at[1].set(b[1]), s0, other)
    out2, _ = vm.update(mixed, g, n, keys)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a[0], b[0], rtol=1e-5, atol=1e-6),
                 out.params, out2.params)
    assert not np.allclose(out2.params["Dense_0"]["kernel"][1], k[1])


def test_vmap_over_configs_equals_each_config_alone():
    """Classifiers of two configs that differ in every LANE_FIELDS scalar, as two lanes of
    one vmapped update (`hp` stacked), give what each config's own update gives (small
    tower, one 16x16 camera: three compiles of the double-backprop update)."""
    spec = {"overhead": jax.ShapeDtypeStruct((16, 16, 3), jnp.uint8)}
    base = vice.VICEConfig(batch_size=4, hidden=(8,), lr=1e-3,
                           encoder_kwargs=(("features", (4,)), ("strides", (2,)),
                                           ("num_spatial", 2), ("latent", 8)))
    other = {"lr": 3e-2, "label_smoothing": 0.0, "grad_penalty": 1.0}
    assert set(other) == set(vice.LANE_FIELDS)
    clfs = [vice.make_vice(c, spec) for c in (base, dataclasses.replace(base, **other))]
    hp = lanes(clfs[0].hparams(), clfs[0].hparams(other))
    rng = np.random.default_rng(0)
    g = {"overhead": rng.integers(0, 255, (2, 4, 16, 16, 3), dtype=np.uint8)}
    n = {"overhead": rng.integers(0, 255, (2, 4, 16, 16, 3), dtype=np.uint8)}
    keys = jax.random.split(jax.random.key(4), 2)
    s0 = jax.jit(jax.vmap(clfs[0].init))(SEEDS)
    s1, m1 = jax.jit(jax.vmap(clfs[0].update))(s0, g, n, keys, hp)
    for i, clf in enumerate(clfs):
        lane = lambda t: jax.tree.map(lambda x: x[i], t)
        ref, m_ref = jax.jit(clf.update)(lane(s0), lane(g), lane(n), keys[i])
        for a, b in zip(jax.tree.leaves((lane(s1), lane(m1))), jax.tree.leaves((ref, m_ref))):
            # the vmapped conv sums in another order: float32 rounding at the leaf's own
            # scale (a 1e-2 entry of a kernel whose entries reach 11 differed by 1.4e-6,
            # one ulp of 11, on an AVX2-only VM)
            b = np.asarray(b)
            np.testing.assert_allclose(np.asarray(a), b, rtol=2e-5,
                                       atol=1e-6 * max(1.0, float(np.abs(b).max())))
    assert float(m1["loss"][0]) != pytest.approx(float(m1["loss"][1]), rel=1e-3)
    with pytest.raises(ValueError, match="label_smoothing"):
        clfs[0].hparams({"label_smoothing": 1.0})


def test_sample_goals_shares_index_across_cameras():
    pool = {c: jnp.broadcast_to(jnp.arange(10, dtype=jnp.uint8)[:, None, None, None] + i,
                                (10, H, W, 3)) for i, c in enumerate(CAMS)}
    out = vice.sample_goals(pool, jax.random.key(0), 25)
    assert out["overhead"].shape == (25, H, W, 3) and out["overhead"].dtype == jnp.uint8
    idx = np.asarray(out["overhead"][:, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(out["palm"][:, 0, 0, 0]), idx + 1)
    assert len(set(idx.tolist())) < 25  # with replacement: 25 draws from 10


def test_cameras_subset():
    ag = vice.make_vice(vice.VICEConfig(batch_size=B, hidden=(8,), encoder_kwargs=ENC,
                                        cameras=("palm",)), SPEC)
    s = jax.eval_shape(ag.init, jax.random.key(0))  # shapes only: nothing to compile
    assert set(s.params) == {"enc_palm", "Dense_0", "Dense_1"}
    assert jax.eval_shape(ag.reward, s, {"palm": red(1, 2)["palm"]}).shape == (2,)


# ---------------------------------------------------------------- validation

@pytest.mark.parametrize("field,value", [
    ("lr", 0.0), ("batch_size", 0), ("batch_size", 2.5), ("mixup_alpha", -1.0),
    ("label_smoothing", 1.0), ("grad_penalty", -0.1), ("hidden", ()), ("hidden", (0,)),
    ("feature_dropout", 1.0), ("head_dropout", -0.1), ("encoder", "resnet"),
    ("encoder_kwargs", {"latent": 4}), ("cameras", ()), ("cameras", "palm"),
])
def test_bad_config_names_field(field, value):
    with pytest.raises(ValueError, match=rf"VICEConfig\.{field}="):
        vice.VICEConfig(**{field: value})


def test_bad_cameras_for_spec():
    with pytest.raises(ValueError, match="cameras"):
        vice.make_vice(vice.VICEConfig(cameras=("wrist",)), SPEC)
    with pytest.raises(ValueError, match="camera"):
        vice.make_vice(vice.VICEConfig(), {"state": SPEC["state"]})
