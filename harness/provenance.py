"""Where a number was measured: card, date and library versions, for benchmark JSON."""

from __future__ import annotations

import datetime
import importlib.metadata as md
import os
import platform

import jax


def environment() -> dict:
    dev = jax.devices()[0]
    def ver(name):
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            return None
    return {
        "card": getattr(dev, "device_kind", str(dev)),
        "backend": jax.default_backend(),
        "device_count": jax.device_count(),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "mujoco": ver("mujoco"),
        "mujoco_mjx": ver("mujoco-mjx"),
        "brax": ver("brax"),
        # compiler flags change what is measured (e.g. command buffers off for a profile)
        **({"xla_flags": os.environ["XLA_FLAGS"].strip()}
           if os.environ.get("XLA_FLAGS", "").strip() else {}),
    }
