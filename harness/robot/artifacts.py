"""Load an ART_DIR written by `reboot export` and check it against the robot it will drive.

Everything is checked before the first command is sent: the manifest's format, each file's
sha256, that this jax can call the serialized programs (jax.export's calling-convention
window), and, given the robot's own report, joint count and order, cameras, image size and
control rate. A mismatch is one `ArtifactError` line naming the field, the artifact's value
and the robot's.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from typing import Any, Callable, NamedTuple

import numpy as np

FORMAT = 2  # the manifest format this loader reads (harness/export.py writes it)


class ArtifactError(ValueError):
    """ART_DIR cannot drive this robot (or this jax): the message says which field."""


class Artifacts(NamedTuple):
    manifest: dict
    policy: Callable  # obs dict (batched) -> actions [b, A] in [-1, 1]
    classifier: Callable | None  # camera frames -> {"logit", "reward"}; None: ground truth
    resets: dict  # "multi" / "single" -> BC pick-up policy (empty for oracle-reset runs)


# what `reboot export` writes into manifest.json (format 2)
MANIFEST_KEYS = ("format", "created", "versions", "run", "robot", "reset_robot", "reset",
                 "reward", "episode_length", "run_meta", "prior_format", "artifacts")


def _read_manifest(art_dir: pathlib.Path) -> dict:
    path = art_dir / "manifest.json"
    if not path.exists():
        raise ArtifactError(f"{art_dir}: no manifest.json (not an export directory; write one "
                            "with `reboot export RUN_DIR --out ART_DIR`)")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ArtifactError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(manifest, dict):
        raise ArtifactError(f"{path}: not a manifest (a JSON object)")
    if manifest.get("format") != FORMAT:
        raise ArtifactError(f"{path}: format {manifest.get('format')!r}; this loader reads "
                            f"format {FORMAT} (export the run again with this harness)")
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise ArtifactError(f"{path}: lacks {', '.join(missing)} (format {FORMAT} has "
                            f"{', '.join(MANIFEST_KEYS)}); export again")
    if not isinstance(manifest["artifacts"], dict) or "policy" not in manifest["artifacts"]:
        raise ArtifactError(f"{path}: artifacts={manifest['artifacts']!r}; allowed a mapping "
                            "with at least 'policy'")
    return manifest


def _load_one(art_dir: pathlib.Path, name: str, entry: dict, platform: str):
    from jax import export as jax_export

    path = art_dir / entry["file"]
    if not path.exists():
        raise ArtifactError(f"{path}: missing (artifact {name!r} of the manifest)")
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise ArtifactError(f"{path}: sha256 differs from the manifest's (a changed or "
                            "truncated file); export again")
    lo = jax_export.minimum_supported_calling_convention_version
    hi = jax_export.maximum_supported_calling_convention_version
    v = entry["calling_convention_version"]
    if not lo <= v <= hi:
        import jax
        raise ArtifactError(f"{name}: calling_convention_version {v}; jax {jax.__version__} "
                            f"calls {lo}..{hi} (export with a jax inside that window)")
    if platform not in entry["platforms"]:
        raise ArtifactError(f"{name}: exported for {entry['platforms']}, this machine runs "
                            f"{platform!r}; export with --platforms {platform}")
    try:
        return jax_export.deserialize(bytearray(data))
    except Exception as e:  # flatbuffer/StableHLO errors carry no field names
        raise ArtifactError(f"{path}: cannot be read by this jax ({type(e).__name__}: {e})"
                            ) from None


def check_robot(manifest: dict, robot: dict, key: str = "robot") -> None:
    """Compare what the artifacts expect (`manifest[key]`) with the robot's report: a dict
    with any of finger_joints, cameras, image_size, control_hz. Raises ArtifactError."""
    want = manifest[key]
    checks = [("finger_joints", list), ("cameras", list), ("image_size", lambda v: v)]
    for field, norm in checks:
        if field in robot and norm(robot[field]) != norm(want[field]):
            raise ArtifactError(f"{field}: the artifacts expect {want[field]!r}, the robot "
                                f"reports {robot[field]!r}")
    if "control_hz" in robot and abs(float(robot["control_hz"]) - want["control_hz"]) > 1e-6:
        raise ArtifactError(f"control_hz: the artifacts expect {want['control_hz']}, the robot "
                            f"reports {robot['control_hz']}")


def _callable(exp) -> Callable:
    """obs -> outputs as numpy; an artifact whose manifest entry lists `params` (the live
    ones `reboot train --robot` sends) is called as (params, obs)."""
    def call(*args) -> Any:
        import jax
        return jax.tree.map(np.asarray, exp.call(*args))
    call.exported = exp
    return call


def load(art_dir, robot: dict | None = None, platform: str | None = None) -> Artifacts:
    """Read and check ART_DIR; `robot`: the robot's report (see `check_robot`), checked
    against the in-hand spec; `platform`: where the programs will run (default jax's)."""
    import jax

    art_dir = pathlib.Path(art_dir)
    manifest = _read_manifest(art_dir)
    if robot is not None:
        check_robot(manifest, robot)
    platform = platform or jax.default_backend()
    platform = "cuda" if platform == "gpu" else platform
    loaded = {name: _callable(_load_one(art_dir, name, e, platform))
              for name, e in manifest["artifacts"].items()}
    if "policy" not in loaded:
        raise ArtifactError(f"{art_dir}: the manifest lists no policy artifact")
    return Artifacts(manifest, loaded["policy"], loaded.get("classifier"),
                     {k.removeprefix("reset_"): v for k, v in loaded.items()
                      if k.startswith("reset_")})
