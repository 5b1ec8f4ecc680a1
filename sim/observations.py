"""The observation slot table (paper §3.3, Appendix A): every slot, its width and who sees it.

One table builds both the actor and the critic inputs; the variants pick rows from it by kind:

- `deployable`: onboard on the real robot (proprioception, role, time-to-go, history): every
  actor variant gets these.
- `opponent`: the opponent's true relative state (eq. 5), simulator-only.
- `terrain`: simulator-only terrain information: heading, wall rays, height scan (eq. 5).
- `critic`: extra simulator state only the critic sees.

Variants: `privileged` gets deployable + opponent + terrain; `partial_vision` gets deployable +
terrain and, instead of the opponent's state, the estimator latent (sim/estimator.py);
`full_vision` gets deployable and the latent only (eq. 8). The latent is appended by the
policy side, not by the env. The critic always gets every slot (asymmetric actor-critic, eq. 6).
"""

from __future__ import annotations

import dataclasses

PROPRIO_WIDTH = 33  # eq. 2: v (3) + omega (3) + gravity (3) + q (12) + qdot (12)

VARIANT_KINDS = {
    "privileged": ("deployable", "opponent", "terrain"),
    "partial_vision": ("deployable", "terrain"),
    "full_vision": ("deployable",),
}
VISION_VARIANTS = ("partial_vision", "full_vision")
CRITIC_KINDS = ("deployable", "opponent", "terrain", "critic")


@dataclasses.dataclass(frozen=True)
class Slot:
    name: str
    width: int
    kind: str  # deployable | opponent | terrain | critic
    doc: str


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    history_len: int = 10
    """H in eq. 3: proprio frames x_{t-H+1} .. x_t (the current frame included)."""
    wall_rays: int = 8
    """Planar rays from the base, evenly spaced in the yaw frame, starting straight ahead."""
    wall_ray_range_m: float = 5.0
    """Wall distances are clipped at this range and divided by it (features in [0, 1])."""
    height_scan_x_m: tuple[float, ...] = (-0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8)
    """Forward offsets of the height-scan grid in the yaw frame (ahead of the robot weighted)."""
    height_scan_y_m: tuple[float, ...] = (-0.3, -0.15, 0.0, 0.15, 0.3)
    """Lateral offsets of the height-scan grid in the yaw frame."""


def observation_slots(cfg: ObservationConfig) -> tuple[Slot, ...]:
    """Every observation slot in the order they are concatenated."""
    scan = len(cfg.height_scan_x_m) * len(cfg.height_scan_y_m)
    return (
        Slot("base_lin_vel", 3, "deployable", "base linear velocity, body frame [m/s] (state estimator)"),
        Slot("base_ang_vel", 3, "deployable", "base angular velocity, body frame [rad/s] (IMU)"),
        Slot("projected_gravity", 3, "deployable", "unit gravity direction in the body frame (IMU)"),
        Slot("joint_pos", 12, "deployable", "joint positions minus the standing pose [rad]"),
        Slot("joint_vel", 12, "deployable", "joint velocities [rad/s]"),
        Slot("role", 2, "deployable", "one-hot (predator, prey)"),
        Slot("time_to_go", 1, "deployable", "(T - t) / T, 1 at reset, 1/T on the last step"),
        Slot(
            "proprio_history", cfg.history_len * PROPRIO_WIDTH, "deployable",
            "the last H proprio frames (the 5 slots above), oldest first, current frame last",
        ),
        Slot("opponent_rel_pos", 3, "opponent", "opponent base minus own base, egocentric yaw frame [m]"),
        Slot("opponent_rel_vel", 3, "opponent", "opponent minus own base velocity, egocentric yaw frame [m/s]"),
        Slot("heading", 2, "terrain", "absolute heading (cos yaw, sin yaw)"),
        Slot(
            "wall_distance", cfg.wall_rays, "terrain",
            "distance to the nearest wall along planar yaw-frame rays / wall_ray_range_m, in [0, 1]",
        ),
        Slot(
            "height_scan", scan, "terrain",
            "ground height at a yaw-frame grid around the base minus the ground height under the "
            "base [m] (0 on flat ground), x-major",
        ),
        Slot("base_height", 1, "critic", "base height above the ground under it [m]"),
        Slot("foot_contact", 4, "critic", "1 where a foot (FL, FR, RL, RR) carries > 1 N normal force"),
    )


def variant_slots(cfg: ObservationConfig, variant: str) -> tuple[Slot, ...]:
    if variant not in VARIANT_KINDS:
        raise ValueError(f"unknown observation variant {variant!r}; known: {sorted(VARIANT_KINDS)}")
    kinds = VARIANT_KINDS[variant]
    return tuple(s for s in observation_slots(cfg) if s.kind in kinds)


def critic_slots(cfg: ObservationConfig) -> tuple[Slot, ...]:
    return tuple(s for s in observation_slots(cfg) if s.kind in CRITIC_KINDS)


def slot_offsets(slots: tuple[Slot, ...]) -> dict[str, slice]:
    """Where each slot lives in the concatenated vector."""
    offsets, start = {}, 0
    for s in slots:
        offsets[s.name] = slice(start, start + s.width)
        start += s.width
    return offsets


def width(slots: tuple[Slot, ...]) -> int:
    return sum(s.width for s in slots)


def describe(cfg: ObservationConfig, variant: str = "privileged") -> str:
    """A readable table of the actor and critic layouts (for docs and `pounce sim obs`)."""
    lines = []
    for title, slots in (("actor", variant_slots(cfg, variant)), ("critic", critic_slots(cfg))):
        lines.append(f"{title} ({variant if title == 'actor' else 'privileged'}): {width(slots)}")
        for name, sl in slot_offsets(slots).items():
            slot = next(s for s in slots if s.name == name)
            lines.append(f"  [{sl.start:4d}:{sl.stop:4d}] {name:18s} {slot.width:4d}  {slot.doc}")
    return "\n".join(lines)
