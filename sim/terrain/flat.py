"""The flat arena: floor plane at z = 0 inside four walls at x, y = +-half_size_m, no safe zone."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim.terrain import boxes


class FlatTerrain:
    """One level (difficulty 0), no per-env geometry: the layout only carries its level."""

    name = "flat"
    box_slots = 0
    num_levels = 1

    def __init__(self, env_config):
        self.arena = env_config.arena
        self.half_size_m = env_config.arena.half_size_m
        self.spawn_min_separation_m = env_config.spawn_min_separation_m
        self.spawn_max_separation_m = env_config.spawn_max_separation_m
        self.spawn_wall_margin_m = env_config.spawn_wall_margin_m

    def bind(self, mj_model):
        """Nothing to look up: the flat model has no terrain geoms."""

    def level_of(self, difficulty: float) -> int:
        if difficulty != 0.0:
            raise ValueError(f"the flat terrain has only difficulty 0, got {difficulty}")
        return 0

    def difficulty_of(self, level):
        return jnp.zeros_like(jnp.asarray(level, jnp.float32))

    def sample_layout(self, key, level_cap):
        return {"level": jnp.zeros((), jnp.int32)}

    def apply(self, model, layout):
        return model

    def place(self, data, layout):
        return data

    def sample_spawn(self, key, layout):
        """Random (x, y, yaw) per role inside the arena, at least spawn_min_separation_m apart
        (and at most spawn_max_separation_m, when set)."""
        bound = self.half_size_m - self.spawn_wall_margin_m
        separation = self.spawn_min_separation_m
        k_pred, k_prey, k_yaw = jax.random.split(key, 3)
        pred_xy = jax.random.uniform(k_pred, (2,), minval=-bound, maxval=bound)
        # Rejection sampling with a fixed candidate count (jit needs static shapes); with a 10 m
        # arena all 16 candidates fail with probability < 1e-11, and then the fallback below is
        # exactly min-separation away from the predator, towards the arena centre (in bounds).
        if self.spawn_max_separation_m is None:
            candidates = jax.random.uniform(k_prey, (16, 2), minval=-bound, maxval=bound)
            ok = jnp.linalg.norm(candidates - pred_xy, axis=-1) >= separation
        else:
            # A distance range: candidates on the annulus around the predator (uniform in
            # area), kept where they fall inside the spawn bounds.
            k_r, k_angle = jax.random.split(k_prey)
            lo, hi = separation, self.spawn_max_separation_m
            r = jnp.sqrt(jax.random.uniform(k_r, (64,), minval=lo * lo, maxval=hi * hi))
            angle = jax.random.uniform(k_angle, (64,), minval=-jnp.pi, maxval=jnp.pi)
            candidates = pred_xy + r[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
            ok = jnp.all(jnp.abs(candidates) <= bound, axis=-1)
        norm = jnp.linalg.norm(pred_xy)
        to_centre = jnp.where(norm > 1e-3, -pred_xy / jnp.maximum(norm, 1e-3), jnp.array([1.0, 0.0]))
        fallback = pred_xy + separation * to_centre
        prey_xy = jnp.where(jnp.any(ok), candidates[jnp.argmax(ok)], fallback)
        yaw = jax.random.uniform(k_yaw, (2,), minval=-jnp.pi, maxval=jnp.pi)
        return {
            "predator": jnp.concatenate([pred_xy, yaw[:1]]),
            "prey": jnp.concatenate([prey_xy, yaw[1:]]),
        }

    def height(self, layout, xy):
        """Ground height [m] at planar points [..., 2] -> [...]."""
        return jnp.zeros(xy.shape[:-1], dtype=xy.dtype)

    def wall_distance(self, layout, origin, directions_xy, max_range_m: float):
        """Distance [m] from the base origin [3] along unit planar directions [K, 2] to the
        first wall, clipped at max_range_m -> [K]."""
        return boxes.arena_wall_distance(origin[:2], directions_xy, self.half_size_m, max_range_m)

    def in_safe_zone(self, layout, xy):
        """Whether planar points [..., 2] are inside the safe zone -> bool [...]."""
        return jnp.zeros(xy.shape[:-1], dtype=bool)
