"""MobileNetV3-Small: parameter count against a hand derivation, feature-map shapes, weights
round trip, the torchvision converter against a numpy PyTorch-convention forward, shape-
mismatch errors, freezing, and one RLPD update with the encoder plugged in."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from algos import mobilenet as mn

# The test's own copy of Table 2 (Howard et al. 2019) / torchvision mobilenet_v3_small:
# (in, kernel, expanded, out, SE, activation, stride); stem 3->16 3x3/2 HS, last 96->576 1x1 HS
TABLE = [(16, 3, 16, 16, 1, "RE", 2), (16, 3, 72, 24, 0, "RE", 2), (24, 3, 88, 24, 0, "RE", 1),
         (24, 5, 96, 40, 1, "HS", 2), (40, 5, 240, 40, 1, "HS", 1), (40, 5, 240, 40, 1, "HS", 1),
         (40, 5, 120, 48, 1, "HS", 1), (48, 5, 144, 48, 1, "HS", 1), (48, 5, 288, 96, 1, "HS", 2),
         (96, 5, 576, 96, 1, "HS", 1), (96, 5, 576, 96, 1, "HS", 1)]
# SE squeeze = make_divisible(expanded // 4, 8), written out by hand:
SQUEEZE = {16: 8, 96: 24, 240: 64, 120: 32, 144: 40, 288: 72, 576: 144}
EPS = 1e-3


def expected_param_count():
    """Per conv+BN: conv weights + 2 per channel (gamma, beta / scale, bias; running stats
    are buffers, not params). SE: two 1x1 convs with bias."""
    n = 3 * 16 * 9 + 2 * 16                               # stem: 464
    for cin, k, e, out, se, _, _ in TABLE:
        if e != cin:
            n += cin * e + 2 * e                          # expand
        n += k * k * e + 2 * e                            # depthwise
        if se:
            sq = SQUEEZE[e]
            n += (e * sq + sq) + (sq * e + e)             # fc1, fc2
        n += e * out + 2 * out                            # project
    return n + 96 * 576 + 2 * 576                         # last: 56,448


def test_param_count_matches_torchvision_features():
    # Blocks by hand: 744, 3864, 5416, 13736, 57264, 57264, 21968, 29800, 91848, 294096,
    # 294096; + stem 464 + last 56448 = 927,008. Cross-check: torchvision's whole model has
    # 2,542,856 params, its classifier 576*1024+1024 + 1024*1000+1000 = 1,615,848.
    assert expected_param_count() == 927_008 == 2_542_856 - 1_615_848
    shapes = jax.eval_shape(mn.init_backbone, jax.random.key(0))
    assert sum(int(np.prod(s.shape)) for s in jax.tree.leaves(shapes)) == 927_008


@pytest.mark.parametrize("size, out", [(64, 2), (128, 4)])
def test_feature_map_shape(size, out):
    p = jax.eval_shape(mn.init_backbone, jax.random.key(0))
    y = jax.eval_shape(lambda p, x: mn.MobileNetV3Small().apply({"params": p}, x), p,
                       jax.ShapeDtypeStruct((2, size, size, 3), jnp.uint8))
    assert y.shape == (2, out, out, 576)


# ---------------------------------------------------------------- shared pieces

@pytest.fixture(scope="module")
def backbone_apply():
    return jax.jit(lambda p, x: mn.MobileNetV3Small().apply({"params": p}, x))


SMALL = dict(num_spatial=2, latent=8)  # one encoder config, so compiles are shared


@pytest.fixture(scope="module")
def enc_apply():
    return jax.jit(mn.MobileNetEncoder(**SMALL).apply)


@pytest.fixture(scope="module")
def enc_params():
    return jax.jit(mn.MobileNetEncoder(**SMALL).init)(jax.random.key(2), images(0))["params"]


def images(seed, shape=(2, 32, 32, 3)):
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def random_backbone(seed):
    """Random values (not the init distribution) in the backbone's tree layout."""
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(mn.init_backbone, jax.random.key(0))
    return jax.tree.map(lambda s: (0.3 * rng.standard_normal(s.shape)).astype(np.float32),
                        shapes)


def test_save_load_round_trip(tmp_path, backbone_apply, enc_apply, enc_params):
    params = random_backbone(0)
    path = str(tmp_path / "w.npz")
    mn.save_weights(path, params)
    loaded = mn.load_weights(path)
    assert jax.tree.structure(loaded) == jax.tree.structure(params)
    x = images(1)
    ref = np.asarray(backbone_apply(params, x))
    np.testing.assert_array_equal(np.asarray(backbone_apply(loaded, x)), ref)

    # an encoder built with weights=path (another seed) gets exactly these values at init
    p1 = jax.jit(mn.MobileNetEncoder(**SMALL, weights=path).init)(jax.random.key(1),
                                                                  x)["params"]
    jax.tree.map(np.testing.assert_array_equal, p1[mn.BACKBONE], params)
    # and init_with_weights does the same to an already-initialised plain encoder's tree
    p2 = mn.init_with_weights(enc_params, path)
    jax.tree.map(np.testing.assert_array_equal, p2[mn.BACKBONE], params)
    p2 = {**p2, **{k: v for k, v in p1.items() if k != mn.BACKBONE}}  # same head
    np.testing.assert_array_equal(np.asarray(enc_apply({"params": p2}, x)),
                                  np.asarray(enc_apply({"params": p1}, x)))
    # the file is only needed at init: trained params still apply once it is gone
    os.remove(path)
    y = jax.eval_shape(mn.MobileNetEncoder(**SMALL, weights=path).apply, {"params": p1}, x)
    assert y.shape == (2, SMALL["latent"])


# ---------------------------------------------------------------- torchvision converter

def torch_layers():
    """[(torch prefix, kind, cin, cout, kernel, stride, groups, act)] in torchvision order."""
    out = [("features.0.", "cba", 3, 16, 3, 2, 1, "HS")]
    for i, (cin, k, e, o, se, act, s) in enumerate(TABLE):
        pre, j = f"features.{i + 1}.block.", 0
        if e != cin:
            out.append((f"{pre}{j}.", "cba", cin, e, 1, 1, 1, act)); j += 1
        out.append((f"{pre}{j}.", "cba", e, e, k, s, e, act)); j += 1
        if se:
            out.append((f"{pre}{j}.", "se", e, SQUEEZE[e], 1, 1, 1, None)); j += 1
        out.append((f"{pre}{j}.", "cba", e, o, 1, 1, 1, None))
        out.append((None, "res", cin, o, 0, s, 0, None))  # marker: residual if s==1, cin==o
    out.append(("features.12.", "cba", 96, 576, 1, 1, 1, "HS"))
    return out


def synthetic_state_dict(seed):
    rng = np.random.default_rng(seed)
    sd = {}
    for pre, kind, cin, cout, k, _, g, _ in torch_layers():
        if kind == "cba":
            sd[pre + "0.weight"] = rng.normal(0, np.sqrt(2 / (cin // g * k * k)),
                                              (cout, cin // g, k, k))
            sd[pre + "1.weight"] = rng.uniform(0.5, 1.5, cout)
            sd[pre + "1.bias"] = rng.normal(0, 0.1, cout)
            sd[pre + "1.running_mean"] = rng.normal(0, 0.1, cout)
            sd[pre + "1.running_var"] = rng.uniform(0.5, 1.5, cout)
            sd[pre + "1.num_batches_tracked"] = np.array(7)
        elif kind == "se":
            sd[pre + "fc1.weight"] = rng.normal(0, np.sqrt(1 / cin), (cout, cin, 1, 1))
            sd[pre + "fc1.bias"] = rng.normal(0, 0.1, cout)
            sd[pre + "fc2.weight"] = rng.normal(0, np.sqrt(1 / cout), (cin, cout, 1, 1))
            sd[pre + "fc2.bias"] = rng.normal(0, 0.1, cin)
    sd["classifier.0.weight"] = rng.normal(size=(1024, 576))  # must be ignored
    sd["classifier.0.bias"] = rng.normal(size=1024)
    return {k: v.astype(np.float32) for k, v in sd.items()}


def np_conv(x, w, stride, groups):
    """PyTorch Conv2d, NCHW / OIHW, symmetric padding (k-1)//2, no bias."""
    k = w.shape[-1]
    p = (k - 1) // 2
    x = np.pad(x, ((0, 0), (0, 0), (p, p), (p, p)))
    n, c, h, wd = x.shape
    o = w.shape[0]
    ho, wo = (h - k) // stride + 1, (wd - k) // stride + 1
    xg = x.reshape(n, groups, c // groups, h, wd)
    wg = w.reshape(groups, o // groups, c // groups, k, k)
    out = np.zeros((n, groups, o // groups, ho, wo))
    for i in range(k):
        for j in range(k):
            patch = xg[:, :, :, i:i + stride * ho:stride, j:j + stride * wo:stride]
            out += np.einsum("ngchw,goc->ngohw", patch, wg[:, :, :, i, j])
    return out.reshape(n, o, ho, wo)


def np_torch_forward(sd, img):
    """torchvision mobilenet_v3_small.features in eval mode, float64, written from the table."""
    hs = lambda v: v * np.clip(v + 3, 0, 6) / 6  # noqa: E731
    acts = {"HS": hs, "RE": lambda v: np.maximum(v, 0), None: lambda v: v}
    sd = {k: np.asarray(v, np.float64) for k, v in sd.items()}
    x = img.astype(np.float64).transpose(0, 3, 1, 2) / 255.0
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])  # ImageNet
    x = (x - mean[:, None, None]) / std[:, None, None]
    block_in = None
    for pre, kind, cin, cout, k, s, g, act in torch_layers():
        if kind == "cba":
            if block_in is None:
                block_in = x
            x = np_conv(x, sd[pre + "0.weight"], s, g)
            bn = lambda n: sd[pre + "1." + n][:, None, None]  # noqa: E731
            x = (x - bn("running_mean")) / np.sqrt(bn("running_var") + EPS) * bn("weight") \
                + bn("bias")
            x = acts[act](x)
        elif kind == "se":
            z = x.mean((2, 3))
            z = np.maximum(z @ sd[pre + "fc1.weight"][:, :, 0, 0].T + sd[pre + "fc1.bias"], 0)
            z = np.clip(z @ sd[pre + "fc2.weight"][:, :, 0, 0].T + sd[pre + "fc2.bias"] + 3,
                        0, 6) / 6
            x = x * z[:, :, None, None]
        else:  # end of a bneck block
            if s == 1 and cin == cout:
                x = x + block_in
            block_in = None
        if pre == "features.0.":
            block_in = None
    return x.transpose(0, 2, 3, 1)


def test_torchvision_converter(tmp_path, backbone_apply):
    sd = synthetic_state_dict(3)
    params = mn.convert_torchvision_state_dict(sd)
    # layouts: a regular 1x1 conv and a depthwise conv are OIHW -> HWIO
    np.testing.assert_array_equal(params["block_1"]["expand"]["conv"]["kernel"],
                                  sd["features.2.block.0.0.weight"].transpose(2, 3, 1, 0))
    dw = params["block_3"]["depthwise"]["conv"]["kernel"]
    assert dw.shape == (5, 5, 1, 96)
    np.testing.assert_array_equal(dw[:, :, 0, 7], sd["features.4.block.1.0.weight"][7, 0])
    # BN folding for one channel, by hand
    c, pre = 5, "features.4.block.1.1."
    g, b, m, v = (float(sd[pre + n][c]) for n in ("weight", "bias", "running_mean",
                                                   "running_var"))
    bn = params["block_3"]["depthwise"]["bn"]
    np.testing.assert_allclose(bn["scale"][c], g / np.sqrt(v + EPS), rtol=1e-6)
    np.testing.assert_allclose(bn["bias"][c], b - m * g / np.sqrt(v + EPS), rtol=1e-5,
                               atol=1e-7)
    # SE 1x1 convs -> Dense (in, out)
    np.testing.assert_array_equal(params["block_0"]["se"]["fc1"]["kernel"],
                                  sd["features.1.block.1.fc1.weight"][:, :, 0, 0].T)

    # a raw torchvision npz (the documented one-liner's output) loads and converts the same
    path = str(tmp_path / "tv.npz")
    np.savez(path, **sd)
    jax.tree.map(np.testing.assert_array_equal, mn.load_weights(path), params)

    # and the whole forward matches torchvision's semantics (padding, groups, SE, residuals)
    x = images(4)
    ref = np_torch_forward(sd, x)
    out = np.asarray(backbone_apply(params, x))
    assert out.shape == ref.shape == (2, 1, 1, 576)
    np.testing.assert_allclose(out, ref, rtol=1e-3, atol=1e-4 * np.abs(ref).max())


def test_shape_mismatch_and_missing_file(tmp_path):
    params = random_backbone(5)
    bad = jax.tree.map(lambda a: a, params)
    bad["block_4"]["se"]["fc1"]["kernel"] = np.zeros((240, 63), np.float32)
    path = str(tmp_path / "bad.npz")
    mn.save_weights(path, bad)
    with pytest.raises(ValueError, match=r"block_4/se/fc1/kernel.*\(240, 63\).*\(240, 64\)"):
        mn.init_with_weights(params, path)
    with pytest.raises(ValueError, match=r"block_4/se/fc1/kernel"):
        jax.eval_shape(mn.MobileNetEncoder(weights=path).init, jax.random.key(0),
                       jax.ShapeDtypeStruct((1, 32, 32, 3), jnp.uint8))
    missing = str(tmp_path / "nope.npz")
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        mn.load_weights(missing)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        mn.load_weights(str(junk))


def test_freeze_stops_backbone_gradient(enc_params):
    # (that gradients do reach an unfrozen backbone is checked in the RLPD test below)
    x = images(6)
    enc = mn.MobileNetEncoder(**SMALL, freeze=True)
    grads = jax.jit(jax.grad(lambda p: jnp.sum(enc.apply({"params": p}, x) *
                                               jnp.arange(8.0))))(enc_params)
    assert all(not np.any(np.asarray(g)) for g in jax.tree.leaves(grads[mn.BACKBONE]))
    head = [g for k, v in grads.items() if k != mn.BACKBONE for g in jax.tree.leaves(v)]
    assert head and all(np.any(np.asarray(g)) for g in head)


def test_plugs_into_rlpd():
    from algos.rlpd import RLPDConfig, make_rlpd

    cfg = RLPDConfig(encoder="mobilenet", batch_size=4, utd=1, num_critics=2, hidden=(32,))
    spec = {"overhead": jax.ShapeDtypeStruct((64, 64, 3), jnp.uint8),
            "state": jax.ShapeDtypeStruct((8,), jnp.float32)}
    agent = make_rlpd(cfg, spec, 3)
    state = jax.jit(agent.init)(jax.random.key(0))
    assert mn.BACKBONE in state.critic_params["obs_encoder"]["enc_overhead"]
    rng = np.random.default_rng(0)
    obs = lambda: {"overhead": rng.integers(0, 256, (1, 4, 64, 64, 3), dtype=np.uint8),  # noqa
                   "state": rng.standard_normal((1, 4, 8)).astype(np.float32)}
    batch = {"obs": obs(), "next_obs": obs(),
             "action": rng.uniform(-1, 1, (1, 4, 3)).astype(np.float32),
             "reward": rng.standard_normal((1, 4)).astype(np.float32),
             "discount_mask": np.ones((1, 4), np.float32)}
    new, metrics = jax.jit(agent.update)(state, batch, jax.random.key(1))
    assert metrics and all(np.isfinite(float(v)) for v in metrics.values())
    assert int(new.step) == 1
    # unfrozen (the default): the critic loss trains the backbone too
    old_bb, new_bb = (s.critic_params["obs_encoder"]["enc_overhead"][mn.BACKBONE]
                      for s in (state, new))
    assert any(np.any(np.asarray(a) != np.asarray(b))
               for a, b in zip(jax.tree.leaves(old_bb), jax.tree.leaves(new_bb)))
