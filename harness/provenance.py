"""Where a number was measured: card, date and library versions, for benchmark JSON."""

from __future__ import annotations

import datetime
import importlib.metadata as md
import os
import platform

import jax


def _cpu_name() -> str:
    """'CPU <model> (<n> cores)': on a CPU backend the device kind is just "cpu"."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        model = names[0] if names else model
    except OSError:
        pass
    return f"CPU {model} ({os.cpu_count()} cores)"


def environment() -> dict:
    dev = jax.devices()[0]
    def ver(name):
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            return None
    return {
        "card": (_cpu_name() if dev.platform == "cpu"
                 else getattr(dev, "device_kind", str(dev))),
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
