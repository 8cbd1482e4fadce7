"""Config validation shared by the algorithm configs: one line naming the field, its value
and what is allowed, raised in `__post_init__` (before anything is traced)."""

from __future__ import annotations

import functools


def check(cfg, ok: bool, field: str, allowed: str) -> None:
    if not ok:
        raise ValueError(f"{type(cfg).__name__}.{field}={getattr(cfg, field)!r}: must be "
                         f"{allowed}")


def checker(cfg):
    """-> need(ok, field, allowed) bound to `cfg`."""
    return functools.partial(check, cfg)
