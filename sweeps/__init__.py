"""The paper's experiments as data (one declarative spec per figure); imports nothing of ours.

`SPECS` maps a spec name to its dict; `load(name)` returns a copy. Specs are added with the
training loop; until then the registry is empty and `load` says so.
"""

from __future__ import annotations

import copy

SPECS: dict[str, dict] = {}


def load(name: str) -> dict:
    if name not in SPECS:
        allowed = ", ".join(SPECS) or "(none yet)"
        raise ValueError(f"sweep={name!r} is unknown; allowed: {allowed}")
    return copy.deepcopy(SPECS[name])
