"""Terrain and curriculum settings as plain dataclasses: importable without JAX or MuJoCo
(profiles, the deploy script and service configs read them)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ConstrainedConfig:
    levels: int = 11
    """Difficulty levels: level i has difficulty i / (levels - 1)."""
    layouts_per_level: int = 64
    """Layouts generated per level (levels x layouts_per_level in the bank)."""
    seed: int = 0
    """The bank's base seed: layout j of a level is generate_layout(seed * 100003 + j, d)."""
    spawn_pairs: int = 32
    """(predator, prey) spawn pairs checked per layout; a reset draws one."""
    current_level_fraction: float = 0.75
    """Share of resets that draw from the env's level cap; the rest draw a level uniformly at
    or below it (so easier layouts keep being played)."""
    max_geom_pairs: int = 24
    """MJX broad phase: per collision group, only this many (geom, geom) pairs nearest by
    bounding sphere are run through the narrow phase (feet vs 24 boxes would be 192)."""
    max_wall_height_m: float = 0.6
    min_height_m: float = 0.04
    """Height of walls, fences and clutter at difficulty 0 (a curb)."""
    max_platform_height_m: float = 0.3
    """Platform height at difficulty 1; its 1 m ramp then climbs at 16.7 deg."""
    max_deck_height_m: float = 0.25
    """Depth of the depression at difficulty 1; its 0.6 m ramps then slope at 22.6 deg."""
    max_slab_tilt_rad: float = 0.15
    corridor_width_m: tuple[float, float] = (2.0, 1.0)
    """Clear corridor width at difficulty 0 and 1 (1.0 m is 1.5 Go2 body lengths)."""
    entrance_width_m: tuple[float, float] = (1.3, 0.8)
    """Safe-zone entrance width at difficulty 0 and 1."""
    safe_zone_side_m: float = 1.4
    step_height_m: float = 0.12
    """Obstacles lower than this count as walkable in the reachability check."""
    robot_half_width_m: float = 0.25
    spawn_clearance_m: float = 0.45
    spawn_min_separation_m: float = 2.0
    prey_min_zone_distance_m: float = 3.0

    def __post_init__(self):
        if self.levels < 1 or self.layouts_per_level < 1 or self.spawn_pairs < 1:
            raise ValueError("constrained: levels, layouts_per_level and spawn_pairs must be >= 1")
        if not 0.0 <= self.current_level_fraction <= 1.0:
            raise ValueError("constrained: current_level_fraction must be in [0, 1]")


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
    enabled: bool = True
    min_episodes: int = 1024
    """Episodes ending at the cap level between two decisions."""
    min_locomotion_success: float = 0.75
    min_prey_win_rate: float = 0.2
    max_prey_win_rate: float = 0.95
    min_speed_reward: float = 0.0
    """Per policy step, after the reward's dt scaling (the instinct term is 7 * dt * (...))."""

    def __post_init__(self):
        if self.min_episodes < 1:
            raise ValueError("curriculum.min_episodes must be >= 1")
        if not 0.0 <= self.min_prey_win_rate <= self.max_prey_win_rate <= 1.0:
            raise ValueError("curriculum: need 0 <= min_prey_win_rate <= max_prey_win_rate <= 1")
