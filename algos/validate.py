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


def lane_scalars(cfg, fields: tuple, resolved: dict | None = None):
    """-> (hp_of, hparams) for the fields of `cfg` that no shape depends on, which a run may
    give each vmapped lane (`hp`, an array dict) instead of compiling them in as constants.

    hp_of(hp) -> every field's value: `hp`'s entries (traced arrays), the config's (Python
    constants) for the rest; unknown names raise. hparams(overrides=None) -> {field: float32
    scalar}, the config's values with `overrides` and validated as the config validates
    them (`dataclasses.replace`). `resolved`: values for fields the config leaves None."""
    import dataclasses

    import jax.numpy as jnp

    resolved = dict(resolved or {})
    defaults = {**{f: getattr(cfg, f) for f in fields}, **resolved}

    def hp_of(hp) -> dict:
        unknown = sorted(set(hp or {}) - set(fields))
        if unknown:
            raise ValueError(f"hp: unknown field(s) {unknown}; allowed {list(fields)}")
        return {**defaults, **(hp or {})}

    def hparams(overrides: dict | None = None) -> dict:
        overrides = dict(overrides or {})
        hp_of(overrides)  # unknown names
        checked = dataclasses.replace(cfg, **overrides)  # ranges: ValueError names the field
        out = {f: getattr(checked, f) for f in fields}
        out.update({k: v for k, v in resolved.items() if out[k] is None})
        return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}

    return hp_of, hparams
