"""Data-parallel PPO over the cards a learner sees (issue 11): one process, one jitted update,
the batch split over a 1-D device mesh along the env axis and the params replicated.

XLA's SPMD partitioner (GSPMD) turns the update's means over the batch into all-reduces, so the
gradients are averaged across cards and every card ends the update with the same params: the
same PPO as on one card, which tests/learner/test_data_parallel.py checks against a single
device. I use jit's sharding propagation rather than writing `shard_map` + `pmean` by hand: the
update stays the one readable function of services/learner/ppo.py.
"""

from __future__ import annotations

import logging

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from sim import compact

log = logging.getLogger("pounce.learner")

AXIS = "data"


def mesh(devices=None) -> Mesh:
    devices = list(devices if devices is not None else jax.local_devices())
    return Mesh(devices, (AXIS,))


def replicated(m: Mesh) -> NamedSharding:
    return NamedSharding(m, PartitionSpec())


def _split_on(m: Mesh, axis: int | None) -> NamedSharding:
    """Split along `axis` (the env axis), or replicated where a field is not per env."""
    return replicated(m) if axis is None else NamedSharding(m, PartitionSpec(*([None] * axis), AXIS))


def batch_shardings(m: Mesh, vision: bool):
    """Shardings of (CompactTrajectory, VisionCompact | None), each field split on its env
    axis (compact.ENV_AXIS); the padded truncated-step list replicated."""
    traj = compact.CompactTrajectory(**{name: _split_on(m, axis) for name, axis in compact.ENV_AXIS.items()})
    if not vision:
        return traj, None
    return traj, compact.VisionCompact(**{name: _split_on(m, axis) for name, axis in compact.VISION_ENV_AXIS.items()})


class DataParallel:
    """Places a learner's state and batches on the mesh; `place_batch` also says whether the
    batch was split (B envs that do not divide over the cards run replicated, warned once)."""

    def __init__(self, devices=None):
        self.mesh = mesh(devices)
        self.size = self.mesh.devices.size
        self.replicated = replicated(self.mesh)
        self._warned = False

    def place_state(self, tree):
        return jax.device_put(tree, self.replicated)

    def place_batch(self, c: compact.CompactTrajectory, v: compact.VisionCompact | None):
        num_envs = c.log_prob.shape[1]
        if num_envs % self.size:
            if not self._warned:
                log.warning("a batch of %d envs does not split over %d cards: it runs replicated "
                            "(make trajectories_per_update x actor num_envs a multiple of the cards)",
                            num_envs, self.size)
                self._warned = True
            return jax.device_put((c, v), self.replicated), False
        shard_c, shard_v = batch_shardings(self.mesh, v is not None)
        return (jax.device_put(c, shard_c), None if v is None else jax.device_put(v, shard_v)), True
