"""Rewards (paper §3.5 and Appendix B), as three tables, one per critic value head.

Each term is a small function of one env's `RewardInputs` returning an unscaled scalar; a table
maps name -> (function, scale) and one comprehension sums it. Scales are the paper's weights,
multiplied by the policy step dt (see `RewardConfig.scale_by_dt`). Every term is logged as
`reward/<role>/<group>/<name>` (scaled).

Non-negative clipping (Appendix B, "only_positive_rewards"). The paper clips the total per-step
reward at zero. We apply it the way legged_gym (where the flag comes from) does: to the dense
part only -- shaping + regularization -- before the sparse event rewards are added, so terminal
penalties (being caught, falling) are never clipped away. The clip shows up only in the
regularization group: `regularization = max(regularization, -shaping)`, so shaping +
regularization >= 0, and the amount it added is logged as `reward/<role>/clip_correction`.
`RewardConfig.only_positive_rewards=False` turns it off.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from sim.scene import DEFAULT_JOINT_POS

HIP_JOINTS = (0, 3, 6, 9)  # abduction joints in the LEGS x JOINTS_PER_LEG order


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    instinct_baseline: float = 1.0
    """The constant "1 +" of eq. 15. With it the dense term is always positive (an alive bonus
    of instinct_scale per step for both roles); set 0 to keep only the progress part."""
    instinct_lambda_s_per_m: float = 1.0
    """lambda in eq. 15 (the paper leaves it open): exp(1) = 2.7x at 1 m/s of gap rate."""
    gap_rate_clip_mps: float = 2.0
    """c in eq. 13: |d_dot| is clipped at c (a Go2 runs ~2-3 m/s)."""
    head_first_eps_mps: float = 0.05
    """epsilon in eq. 14: keeps a standing robot's jitter from reading as head-first motion."""
    scale_by_dt: bool = True
    """Multiply every term by the policy step (0.02 s), as IsaacLab's reward manager and
    legged_gym (the paper's stack) both do: the table's weights are per second, so the dense
    instinct term is worth 7 per second of chase, not 7 per step. Without it returns reach
    ~700 at gamma 0.99 and the value heads spend their capacity on scale."""
    only_positive_rewards: bool = True
    """Appendix B's non-negative clip, applied as described in the module docstring."""
    scales: tuple[tuple[str, float], ...] = ()
    """Overrides of the table scales, as (name, scale) pairs, e.g. (("catch", 100.0),)."""

    def scale(self, name: str, default: float) -> float:
        return dict(self.scales).get(name, default)


class RewardInputs(NamedTuple):
    """Everything one role's reward needs, for one env at one policy step."""

    lin_vel_body: jax.Array  # [3] m/s
    ang_vel_body: jax.Array  # [3] rad/s
    gravity_body: jax.Array  # [3]
    joint_pos: jax.Array  # [12] rad (absolute)
    joint_vel: jax.Array  # [12] rad/s
    prev_joint_vel: jax.Array  # [12]
    action: jax.Array  # [12] in [-1, 1]
    prev_action: jax.Array  # [12]
    torque: jax.Array  # [12] Nm
    prev_torque: jax.Array  # [12]
    penalized_contact_force: jax.Array  # [5] normal force on trunk + 4 calves [N]
    foot_force_normal: jax.Array  # [4] N
    foot_force_tangential: jax.Array  # [4] N
    gap_rate: jax.Array  # () m/s, (d_t - d_{t-1}) / dt
    caught: jax.Array  # () bool, this step's outcome is CAUGHT
    safe_zone: jax.Array  # () bool, this step's outcome is SAFE_ZONE
    timeout: jax.Array  # () bool, this step's outcome is TIMEOUT
    fell: jax.Array  # () bool, this robot tilted past the fall thresholds (eq. 16)
    time_to_go: jax.Array  # () (T - t) / T at this step
    ctrl_dt_s: float


# --- shaping (eqs. 13-15) -------------------------------------------------------------------


def head_first_factor(lin_vel_body, eps):
    """eq. 14: max(0, v_x / (|v_xy| + eps)): 1 moving straight ahead, 0 sideways or backwards."""
    vx, vy = lin_vel_body[0], lin_vel_body[1]
    return jnp.maximum(0.0, vx / (jnp.sqrt(vx * vx + vy * vy) + eps))


def instinct(x: RewardInputs, sign: float, cfg: RewardConfig):
    """eq. 15. sign = -1 for the predator (closing the gap pays), +1 for the prey."""
    gap_rate = jnp.clip(x.gap_rate, -cfg.gap_rate_clip_mps, cfg.gap_rate_clip_mps)  # eq. 13
    a = head_first_factor(x.lin_vel_body, cfg.head_first_eps_mps)
    progress = jnp.exp(sign * cfg.instinct_lambda_s_per_m * gap_rate) - 1.0
    return cfg.instinct_baseline + a * progress


SHAPING = {
    "predator": {"instinct": (lambda x, cfg: instinct(x, -1.0, cfg), 7.0)},
    "prey": {"instinct": (lambda x, cfg: instinct(x, +1.0, cfg), 7.0)},
}

# --- sparse events (eqs. 16-18, Appendix B) -------------------------------------------------

_f = lambda b: b.astype(jnp.float32)  # noqa: E731

SPARSE = {
    "predator": {
        # Time-discounted catch: the earlier the capture, the larger (x (T - t) / T).
        "catch": (lambda x, cfg: _f(x.caught) * x.time_to_go, 50.0),
        # eq. 16's fall indicator; the paper gives no weight for it, 10 is ours.
        "fall": (lambda x, cfg: _f(x.fell), -10.0),
    },
    "prey": {
        "caught": (lambda x, cfg: _f(x.caught), -10.0),
        "safe_zone": (lambda x, cfg: _f(x.safe_zone), 1000.0),
        "survival": (lambda x, cfg: _f(x.timeout), 50.0),
        "fall": (lambda x, cfg: _f(x.fell), -10.0),
    },
}

# --- regularization (Appendix B, Table 5), both roles ---------------------------------------

REGULARIZATION = {
    "lin_vel_z": (lambda x, cfg: jnp.square(x.lin_vel_body[2]), -1.0),
    "ang_vel_xy": (lambda x, cfg: jnp.sum(jnp.square(x.ang_vel_body[:2])), -0.01),
    "orientation": (lambda x, cfg: jnp.sum(jnp.square(x.gravity_body[:2])), -1.0),
    "joint_acc": (
        lambda x, cfg: jnp.sum(jnp.square((x.joint_vel - x.prev_joint_vel) / x.ctrl_dt_s)),
        -2.5e-7,
    ),
    "collision": (lambda x, cfg: jnp.sum(_f(x.penalized_contact_force > 0.1)), -10.0),
    "action_rate": (lambda x, cfg: jnp.sum(jnp.square(x.action - x.prev_action)), -0.01),
    "torque_rate": (lambda x, cfg: jnp.sum(jnp.square(x.torque - x.prev_torque)), -1.0e-7),
    "torque": (lambda x, cfg: jnp.sum(jnp.square(x.torque)), -1.0e-5),
    "hip_deviation": (
        lambda x, cfg: jnp.sum(jnp.abs(x.joint_pos[jnp.array(HIP_JOINTS)] - DEFAULT_JOINT_POS[list(HIP_JOINTS)])),
        -1.5,
    ),
    "joint_deviation": (lambda x, cfg: jnp.sum(jnp.abs(x.joint_pos - DEFAULT_JOINT_POS)), -0.1),
    "foot_stumble": (
        lambda x, cfg: _f(jnp.any(x.foot_force_tangential > 4.0 * jnp.abs(x.foot_force_normal))),
        -1.0,
    ),
}


def _table(table, x, cfg):
    dt = x.ctrl_dt_s if cfg.scale_by_dt else 1.0
    return {name: cfg.scale(name, scale) * dt * fn(x, cfg) for name, (fn, scale) in table.items()}


def role_rewards(role: str, x: RewardInputs, cfg: RewardConfig):
    """-> ({group: scalar}, {metric name: scalar}) for one role in one env."""
    terms = {
        "shaping": _table(SHAPING[role], x, cfg),
        "sparse": _table(SPARSE[role], x, cfg),
        "regularization": _table(REGULARIZATION, x, cfg),
    }
    groups = {group: sum(t.values()) for group, t in terms.items()}
    correction = jnp.zeros(())
    if cfg.only_positive_rewards:
        clipped = jnp.maximum(groups["regularization"], -groups["shaping"])
        correction = clipped - groups["regularization"]
        groups["regularization"] = clipped
    metrics = {
        f"reward/{role}/{group}/{name}": value
        for group, t in terms.items()
        for name, value in t.items()
    }
    metrics[f"reward/{role}/clip_correction"] = correction
    return groups, metrics
