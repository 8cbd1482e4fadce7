"""Where a run's lanes live: one device, or split over every local device of one host.

A run's lanes (seeds x scratch seeds x `run.lanes` arms) are one vmap axis, so spreading
them over N devices needs no new program: the carry and the per-lane inputs are placed with
a `NamedSharding` over a one-axis mesh, the shared inputs (prior buffer, goal images, BC
reset parameters) replicated, and `jax.jit` partitions the same vmapped iteration (GSPMD):
each device steps its lanes' envs and updates their networks, and the episode loop's
reductions over lanes (the while loop's "any lane still running") become all-reduces.
Results equal the one-device run's up to float rounding (XLA may fuse differently).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

LANE_AXIS = "lanes"


class Placement(NamedTuple):
    """`lanes(tree)` puts leaves with a leading lane axis on their devices, `shared(tree)`
    copies leaves to every device; with one device both are identity."""
    devices: tuple
    lane_sharding: NamedSharding | None
    shared_sharding: NamedSharding | None

    def lanes(self, tree):
        return tree if self.lane_sharding is None else jax.device_put(tree, self.lane_sharding)

    def shared(self, tree):
        return (tree if self.shared_sharding is None
                else jax.device_put(tree, self.shared_sharding))


def single() -> Placement:
    """Today's behaviour: everything on jax's default device."""
    return Placement((), None, None)


def over(devices, n_lanes: int) -> Placement:
    """The lanes split evenly over `devices` (a list of jax devices, or an int: that many
    of `jax.local_devices()`); raises ValueError when they do not divide."""
    local = jax.local_devices()
    if isinstance(devices, int):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices={devices}: allowed 1..{len(local)} (this host's "
                             f"{local[0].platform} devices)")
        devices = local[:devices]
    devices = tuple(devices)
    if len(devices) == 1:
        return single() if devices[0] == jax.devices()[0] else Placement(
            devices, *(NamedSharding(Mesh(np.array(devices), (LANE_AXIS,)), s)
                       for s in (PartitionSpec(LANE_AXIS), PartitionSpec())))
    if n_lanes % len(devices):
        raise ValueError(f"{n_lanes} lanes (run.seeds + run.scratch_seeds, times the "
                         f"run.lanes arms) do not split over {len(devices)} devices; allowed "
                         f"lane counts that are multiples of {len(devices)}")
    mesh = Mesh(np.array(devices), (LANE_AXIS,))
    return Placement(devices, NamedSharding(mesh, PartitionSpec(LANE_AXIS)),
                     NamedSharding(mesh, PartitionSpec()))
