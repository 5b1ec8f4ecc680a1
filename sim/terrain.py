"""The terrain interface that observations and spawns go through.

A terrain answers three questions about the world, per env, in pure jnp: the ground height
under planar points (the height scan), the distance along planar rays to the nearest wall (the
wall-distance features), and whether a point is in the safe zone. The flat arena answers them
analytically; later terrain families answer the same questions for their per-env layouts, so
`sim/env.py` never special-cases a terrain.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from sim.scene import ArenaConfig


@dataclasses.dataclass(frozen=True)
class FlatTerrain:
    """Floor plane at z = 0 inside four walls at x, y = +-half_size_m. No safe zone."""

    arena: ArenaConfig = ArenaConfig()
    name: str = "flat"

    @property
    def half_size_m(self) -> float:
        return self.arena.half_size_m

    def height(self, xy):
        """Ground height [m] at planar points [..., 2] -> [...]."""
        return jnp.zeros(xy.shape[:-1], dtype=xy.dtype)

    def wall_distance(self, origin_xy, directions_xy, max_range_m: float):
        """Distance [m] from origin [2] along unit planar directions [K, 2] to the first wall,
        clipped at max_range_m -> [K]. Analytic ray vs the four axis-aligned wall planes."""
        half = self.half_size_m
        # Ray x(t) = o + t u hits the wall on the side u points to at t = (+-half - o) / u.
        with_safe_denominator = jnp.where(jnp.abs(directions_xy) < 1e-9, 1e-9, directions_xy)
        target = jnp.where(directions_xy >= 0, half, -half)
        t = (target - origin_xy[None, :]) / with_safe_denominator
        t = jnp.where(jnp.abs(directions_xy) < 1e-9, jnp.inf, t)
        return jnp.clip(jnp.min(t, axis=-1), 0.0, max_range_m)

    def in_safe_zone(self, xy):
        """Whether planar points [..., 2] are inside the safe zone -> bool [...]."""
        return jnp.zeros(xy.shape[:-1], dtype=bool)


TERRAINS = {"flat": FlatTerrain}
