"""MobileNetV3-Small (Howard et al. 2019, Table 2) as REBOOT's optional image encoder, plus
loaders for ImageNet weights from a LOCAL file (nothing is ever downloaded).

Architecture: the torchvision `mobilenet_v3_small` feature extractor (width 1.0): stem conv
3x3/2 -> 16 (hardswish), the 11 bneck blocks of `BNECK`, a 1x1 conv -> 576 (hardswish).
Squeeze-excite uses ReLU then hardsigmoid with `make_divisible(expanded // 4)` channels.
Convs pad symmetrically by (k - 1) // 2 as PyTorch does; Flax "SAME" pads stride-2 convs
asymmetrically and would shift every feature map against the ImageNet weights. Output: the
feature map `[..., H/32, W/32, 576]` (ceil), no classifier: 64x64 -> 2x2, 128x128 -> 4x4. A
2x2 map is coarse but fine: the RL head's SpatialLearnedEmbeddings still keeps 4 positions.

BatchNorm is folded into a fixed per-channel affine `y = x * scale + bias` whose scale/bias
are ordinary "params" (init 1, 0). Why: the RLPD agent only carries a "params" collection
(`critic.init(...)["params"]`, `apply({"params": p})`), RL minibatches are tiny and correlated
so batch statistics would be harmful anyway, and torchvision's BN in eval mode is exactly this
affine with scale = gamma / sqrt(var + 1e-3), bias = beta - mean * scale (eps 1e-3 is
torchvision's for MobileNetV3). So there is no "batch_stats" collection anywhere; the
loaders return a params tree only. Unfrozen, the affine is fine-tuned with the convs.
Without weights the backbone is a BN-free random net (trainable, but the paper's use is
pretrained ImageNet features).

Weights: `save_weights` / `load_weights` use a compressed .npz of '/'-joined keys with a
format version. `load_weights` also reads a raw torchvision state dict saved as npz, which a
user makes on their own machine with torch:
    sd = torchvision.models.mobilenet_v3_small(weights="IMAGENET1K_V1").state_dict()
    np.savez(path, **{k: v.numpy() for k, v in sd.items()})
(`convert_torchvision_state_dict` does the mapping; classifier keys are ignored).
`MobileNetEncoder(weights=path)` puts the file's values in at `init` (so `critic.init` in
RLPD gives pretrained params with no extra step); `init_with_weights` does the same to an
already-initialised params tree.
"""

from __future__ import annotations

import functools
import os
from typing import Any, Mapping, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from algos.conv import SpatialLearnedEmbeddings

FORMAT_VERSION = 1
ARCH = "mobilenet_v3_small"
BACKBONE = "mobilenet"  # name of the backbone's sub-tree inside MobileNetEncoder's params
BN_EPS = 1e-3
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
STEM_CHANNELS, LAST_CHANNELS = 16, 576


class Bneck(NamedTuple):
    kernel: int
    expanded: int
    out: int
    se: bool
    act: str  # "RE" relu | "HS" hardswish
    stride: int


# Table 2 of the paper (== torchvision mobilenet_v3_small, width 1.0, no dilation)
BNECK: tuple[Bneck, ...] = (
    Bneck(3, 16, 16, True, "RE", 2),
    Bneck(3, 72, 24, False, "RE", 2),
    Bneck(3, 88, 24, False, "RE", 1),
    Bneck(5, 96, 40, True, "HS", 2),
    Bneck(5, 240, 40, True, "HS", 1),
    Bneck(5, 240, 40, True, "HS", 1),
    Bneck(5, 120, 48, True, "HS", 1),
    Bneck(5, 144, 48, True, "HS", 1),
    Bneck(5, 288, 96, True, "HS", 2),
    Bneck(5, 576, 96, True, "HS", 1),
    Bneck(5, 576, 96, True, "HS", 1),
)


def make_divisible(v: float, divisor: int = 8) -> int:
    """Round to a multiple of `divisor` (nearest, >= divisor), never more than 10% down."""
    new = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return new + divisor if new < 0.9 * v else new


# He for convs (ReLU-family activations; Flax's LeCun default makes the random 13-layer net's
# output ~1e-4), LeCun for the SE Dense layers; untruncated so `init_backbone` can match them
CONV_INIT = nn.initializers.variance_scaling(2.0, "fan_in", "normal")
DENSE_INIT = nn.initializers.variance_scaling(1.0, "fan_in", "normal")


def _act(name):
    return {"RE": nn.relu, "HS": jax.nn.hard_swish, None: None}[name]


# ----------------------------------------------------------------------------- layers

class FrozenBN(nn.Module):
    """Eval-mode BatchNorm as a per-channel affine (see module docstring for why)."""

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,))
        bias = self.param("bias", nn.initializers.zeros, (c,))
        return x * scale + bias


class Pointwise(nn.Module):
    """1x1 conv as a matmul (kernel kept in nn.Conv's (1, 1, in, out) layout): same maths,
    ~3x cheaper to compile on XLA:CPU, and 22 of the 34 convs are 1x1."""

    features: int

    @nn.compact
    def __call__(self, x):
        k = self.param("kernel", CONV_INIT, (1, 1, x.shape[-1], self.features))
        return x @ k[0, 0]


class ConvBN(nn.Module):
    """Conv (no bias, PyTorch-style symmetric padding) -> FrozenBN -> activation."""

    features: int
    kernel: int = 1
    stride: int = 1
    groups: int = 1
    act: str | None = None

    @nn.compact
    def __call__(self, x):
        p = (self.kernel - 1) // 2
        if self.kernel == 1 and self.stride == 1 and self.groups == 1:
            x = Pointwise(self.features, name="conv")(x)
        else:
            x = nn.Conv(self.features, (self.kernel, self.kernel), (self.stride, self.stride),
                        padding=((p, p), (p, p)), feature_group_count=self.groups,
                        use_bias=False, kernel_init=CONV_INIT, name="conv")(x)
        x = FrozenBN(name="bn")(x)
        f = _act(self.act)
        return f(x) if f is not None else x


class SqueezeExcite(nn.Module):
    """Global average pool -> fc1 relu -> fc2 hardsigmoid -> channel gate."""

    squeeze: int

    @nn.compact
    def __call__(self, x):
        s = jnp.mean(x, axis=(-3, -2))
        s = nn.relu(nn.Dense(self.squeeze, kernel_init=DENSE_INIT, name="fc1")(s))
        s = jax.nn.hard_sigmoid(nn.Dense(x.shape[-1], kernel_init=DENSE_INIT, name="fc2")(s))
        return x * s[..., None, None, :]


class InvertedResidual(nn.Module):
    """[1x1 expand] -> kxk depthwise (stride) -> [SE] -> 1x1 project; residual if shapes keep."""

    spec: Bneck

    @nn.compact
    def __call__(self, x):
        s, cin = self.spec, x.shape[-1]
        y = x
        if s.expanded != cin:
            y = ConvBN(s.expanded, 1, act=s.act, name="expand")(y)
        y = ConvBN(s.expanded, s.kernel, s.stride, groups=s.expanded, act=s.act,
                   name="depthwise")(y)
        if s.se:
            y = SqueezeExcite(make_divisible(s.expanded // 4), name="se")(y)
        y = ConvBN(s.out, 1, name="project")(y)
        return x + y if (s.stride == 1 and cin == s.out) else y


class MobileNetV3Small(nn.Module):
    """Images `[..., H, W, 3]` (uint8, or float already in [0, 1]) -> `[..., H', W', 576]`.

    ImageNet mean/std normalisation is done here, so weights see the inputs they were
    trained on. Float input is accepted for float-image towers (e.g. VICE mixup)."""

    @nn.compact
    def __call__(self, img):
        assert img.shape[-1] == 3 and img.ndim >= 3, img.shape
        if img.dtype == jnp.uint8:
            x = img.astype(jnp.float32) / 255.0
        else:
            assert jnp.issubdtype(img.dtype, jnp.floating), img.dtype
            x = img.astype(jnp.float32)
        x = (x - jnp.asarray(IMAGENET_MEAN)) / jnp.asarray(IMAGENET_STD)
        lead = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:])
        x = ConvBN(STEM_CHANNELS, 3, 2, act="HS", name="stem")(x)
        for i, spec in enumerate(BNECK):
            x = InvertedResidual(spec, name=f"block_{i}")(x)
        x = ConvBN(LAST_CHANNELS, 1, act="HS", name="last")(x)
        return x.reshape(lead + x.shape[1:])


@functools.lru_cache(maxsize=1)
def backbone_shapes() -> dict:
    """ShapeDtypeStruct tree of the backbone params (independent of the image size)."""
    return jax.eval_shape(lambda: MobileNetV3Small().init(
        jax.random.key(0), jnp.zeros((1, 32, 32, 3), jnp.uint8)))["params"]


def init_backbone(key: jax.Array) -> dict:
    """Fresh random backbone params, distributed as the modules' own initializers (He /
    LeCun normal kernels, BN scale 1, biases 0) but carved out of ONE normal draw: ~70
    separate threefry draws cost ~10-25 s of XLA compile on a CPU, one costs < 1 s."""
    flat = _flatten(backbone_shapes())
    kernels = [k for k in flat if k.endswith("kernel")]
    z = jax.random.normal(key, (sum(int(np.prod(flat[k].shape)) for k in kernels),))
    out, o = {}, 0
    for k, s in flat.items():
        if k.endswith("kernel"):
            n, fan_in = int(np.prod(s.shape)), int(np.prod(s.shape[:-1]))
            gain = 2.0 if k.endswith("conv/kernel") else 1.0
            out[k] = (z[o:o + n] * np.sqrt(gain / fan_in)).reshape(s.shape).astype(s.dtype)
            o += n
        else:
            out[k] = (jnp.ones if k.endswith("bn/scale") else jnp.zeros)(s.shape, s.dtype)
    return _unflatten(out)


class MobileNetEncoder(nn.Module):
    """RL encoder, same contract as `conv.ConvEncoder`: uint8 `[..., H, W, 3]` ->
    MobileNetV3-Small map -> SpatialLearnedEmbeddings -> Dense(latent) -> LayerNorm -> tanh.

    `weights`: path of a local weights file (see `load_weights`), loaded at init. `freeze`:
    stop-gradient on the backbone features, so only the embedding and head train (the
    optimizer still holds the backbone params; their gradients are exactly zero). The
    backbone is one param sub-tree named `BACKBONE`, applied functionally, so the whole tree
    can be swapped by `init_with_weights` and lives in "params" like everything else."""

    num_spatial: int = 8
    latent: int = 50
    weights: str | None = None
    freeze: bool = False

    @nn.compact
    def __call__(self, img):
        assert img.dtype == jnp.uint8 and img.shape[-1] == 3, (img.dtype, img.shape)

        def init_fn(key):
            # Flax also calls this (abstractly) in every apply, to check shapes: read the
            # file only when initialising, so trained params apply without it
            if self.weights is None or not self.is_initializing():
                return init_backbone(key)
            return init_with_weights(backbone_shapes(), self.weights)  # no random draw

        p = self.param(BACKBONE, init_fn)
        x = MobileNetV3Small().apply({"params": p}, img)
        if self.freeze:
            x = jax.lax.stop_gradient(x)
        x = SpatialLearnedEmbeddings(self.num_spatial)(x)
        return jnp.tanh(nn.LayerNorm()(nn.Dense(self.latent)(x)))


# ----------------------------------------------------------------------------- weights I/O

def _flatten(tree: Mapping, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "/"))
        else:
            out[key] = v
    return out


def _unflatten(flat: Mapping[str, Any]) -> dict:
    tree: dict = {}
    for key, v in flat.items():
        node = tree
        *parents, leaf = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return tree


def _is_backbone(tree) -> bool:
    return isinstance(tree, Mapping) and "stem" in tree and "last" in tree


def _find_backbones(tree, path=()) -> list[tuple]:
    """Paths of every MobileNet backbone sub-tree (one per camera encoder)."""
    if _is_backbone(tree):
        return [path]
    if not isinstance(tree, Mapping):
        return []
    return [p for k, v in tree.items() for p in _find_backbones(v, path + (k,))]


def save_weights(path: str, params: Mapping) -> None:
    """Write a backbone params tree (or a tree holding exactly one, e.g. an encoder's) to
    `path` as compressed npz, keys '/'-joined, plus `__format_version__` and `__arch__`."""
    found = _find_backbones(params)
    if len(found) != 1:
        raise ValueError(f"save_weights: expected exactly one MobileNet backbone in the tree, "
                         f"found {len(found)} at {['/'.join(p) for p in found]}")
    sub = params
    for k in found[0]:
        sub = sub[k]
    arrays = {k: np.asarray(v) for k, v in _flatten(sub).items()}
    arrays["__format_version__"] = np.asarray(FORMAT_VERSION)
    arrays["__arch__"] = np.asarray(ARCH)
    with open(path, "wb") as f:  # a file object, so numpy does not append ".npz"
        np.savez_compressed(f, **arrays)


def load_weights(path: str) -> dict:
    """-> backbone params tree (numpy) from `path`: this module's format, or a torchvision
    `mobilenet_v3_small` state dict saved with `np.savez` (converted on the fly)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"MobileNet weights file not found: {path!r} (weights are "
                                "never downloaded; see algos/mobilenet.py for how to make one)")
    st = os.stat(path)
    cached = _load_cached(os.path.abspath(path), st.st_mtime_ns, st.st_size)
    return jax.tree.map(np.array, cached)  # copies: callers may not mutate the cache


@functools.lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int, size: int) -> dict:
    # cached: every camera's encoder (and every re-trace of init) reads the same file
    try:
        with np.load(path, allow_pickle=False) as z:
            flat = {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same clear message
        raise ValueError(f"MobileNet weights {path!r}: not a readable .npz ({e})") from e
    if "__format_version__" in flat:
        ver = int(flat.pop("__format_version__"))
        arch = str(flat.pop("__arch__", ""))
        if ver != FORMAT_VERSION or arch != ARCH:
            raise ValueError(f"MobileNet weights {path!r}: format {ver} / arch {arch!r}, "
                             f"expected {FORMAT_VERSION} / {ARCH!r}")
        return _unflatten(flat)
    if any(k.startswith("features.") or k.startswith("0.0.") for k in flat):
        return convert_torchvision_state_dict(flat)
    raise ValueError(f"MobileNet weights {path!r}: neither this module's format (no "
                     "__format_version__) nor a torchvision state dict (no 'features.*' keys)")


def init_with_weights(params: Mapping, path: str) -> dict:
    """Replace every MobileNet backbone sub-tree in `params` (a backbone tree itself, an
    encoder's, or a whole critic's: one per camera) by the file's values. Keys and shapes
    must match exactly; the first mismatch raises a one-line ValueError."""
    loaded = _flatten(load_weights(path))
    found = _find_backbones(params)
    if not found:
        raise ValueError(f"init_with_weights: no MobileNet backbone in the params tree "
                         f"(top-level keys {sorted(params)})")

    def swap(tree, rest):
        if not rest:
            have = _flatten(tree)
            for k in sorted(set(have) | set(loaded)):
                if k not in loaded:
                    raise ValueError(f"MobileNet weights {path!r}: key {k!r} missing in file")
                if k not in have:
                    raise ValueError(f"MobileNet weights {path!r}: key {k!r} in file is not "
                                     "in the model")
                if tuple(loaded[k].shape) != tuple(have[k].shape):
                    raise ValueError(f"MobileNet weights {path!r}: key {k!r} has shape "
                                     f"{tuple(loaded[k].shape)} in file, "
                                     f"{tuple(have[k].shape)} in the model")
            return _unflatten({k: jnp.asarray(loaded[k], have[k].dtype) for k in have})
        return {k: (swap(v, rest[1:]) if k == rest[0] else v) for k, v in tree.items()}

    for p in found:
        params = swap(params, p)
    return params


def _torch_layers():
    """(flax path, torchvision prefix, kind) for every layer, in torchvision's numbering:
    features.0 stem, features.1..11 blocks (`block.j` counts only present layers),
    features.12 last conv."""
    layers = [(("stem",), "features.0.", "convbn")]
    cin = STEM_CHANNELS
    for i, s in enumerate(BNECK):
        j, base, name = 0, f"features.{i + 1}.block.", f"block_{i}"
        subs = (["expand"] if s.expanded != cin else []) + ["depthwise"] + \
               (["se"] if s.se else []) + ["project"]
        for sub in subs:
            layers.append(((name, sub), f"{base}{j}.", "se" if sub == "se" else "convbn"))
            j += 1
        cin = s.out
    layers.append((("last",), f"features.{len(BNECK) + 1}.", "convbn"))
    return layers


def convert_torchvision_state_dict(state_dict: Mapping[str, np.ndarray]) -> dict:
    """torchvision `mobilenet_v3_small` state dict (numpy arrays; whole model or
    `model.features`) -> backbone params. Conv OIHW -> HWIO (depthwise (C,1,k,k) ->
    (k,k,1,C)); SE 1x1 convs -> Dense (in, out); eval BN folded into FrozenBN's scale/bias.
    `classifier.*` and `num_batches_tracked` are ignored; a missing key raises ValueError."""
    sd = dict(state_dict)
    if not any(k.startswith("features.") for k in sd):
        sd = {f"features.{k}": v for k, v in sd.items()}

    def get(k):
        if k not in sd:
            raise ValueError(f"torchvision state dict: missing key {k!r}")
        return np.asarray(sd[k], np.float64)

    flat = {}
    for path, pre, kind in _torch_layers():
        key = "/".join(path)
        if kind == "se":
            for fc in ("fc1", "fc2"):
                flat[f"{key}/{fc}/kernel"] = get(f"{pre}{fc}.weight")[:, :, 0, 0].T
                flat[f"{key}/{fc}/bias"] = get(f"{pre}{fc}.bias")
        else:
            flat[f"{key}/conv/kernel"] = get(f"{pre}0.weight").transpose(2, 3, 1, 0)
            gamma, beta = get(f"{pre}1.weight"), get(f"{pre}1.bias")
            mean, var = get(f"{pre}1.running_mean"), get(f"{pre}1.running_var")
            scale = gamma / np.sqrt(var + BN_EPS)
            flat[f"{key}/bn/scale"] = scale
            flat[f"{key}/bn/bias"] = beta - mean * scale
    return _unflatten({k: v.astype(np.float32) for k, v in flat.items()})
