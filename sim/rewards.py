"""Rewards (paper §3.5 and Appendix B), as three tables, one per critic value head.

Each term is a small function of one env's `RewardInputs` and the role's weights
(`sim/game_config.py`, per role: `[env.reward.predator]`, `[env.reward.prey]`) returning an
unscaled scalar; a table maps name -> function, the term's weight is the role's field of the same
name, and one comprehension sums them. Weights are the paper's, per second, multiplied by the
policy step dt (see `RewardConfig.scale_by_dt`). Every term is logged as
`reward/<role>/<group>/<name>` (weighted).

Non-negative clipping (Appendix B, "only_positive_rewards"). The paper clips the total per-step
reward at zero. We apply it the way legged_gym (where the flag comes from) does: to the dense
part only -- shaping + regularization -- before the sparse event rewards are added, so terminal
penalties (being caught, falling) are never clipped away. The clip shows up only in the
regularization group: `regularization = max(regularization, -shaping)`, so shaping +
regularization >= 0, and the amount it added is logged as `reward/<role>/clip_correction`.
`RewardConfig.only_positive_rewards=False` turns it off.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from sim.game_config import RewardConfig, RoleRewardWeights
from sim.scene import DEFAULT_JOINT_POS

__all__ = ["RewardConfig", "RewardInputs", "role_rewards", "instinct", "head_first_factor"]

HIP_JOINTS = (0, 3, 6, 9)  # abduction joints in the LEGS x JOINTS_PER_LEG order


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
    obstacle_contact_force: jax.Array  # [5] the part of it from walls and terrain obstacles [N]
    foot_force_normal: jax.Array  # [4] N
    foot_force_tangential: jax.Array  # [4] N
    gap_rate: jax.Array  # () m/s, (d_t - d_{t-1}) / dt
    caught: jax.Array  # () bool, this step's outcome is CAUGHT
    safe_zone: jax.Array  # () bool, this step's outcome is SAFE_ZONE
    timeout: jax.Array  # () bool, this step's outcome is TIMEOUT
    fell: jax.Array  # () bool, this robot fell (eq. 16) or, where those terminate, collided
    time_to_go: jax.Array  # () (T - t) / T at this step
    ctrl_dt_s: float


# --- shaping (eqs. 13-15) -------------------------------------------------------------------


def head_first_factor(lin_vel_body, eps):
    """eq. 14: max(0, v_x / (|v_xy| + eps)): 1 moving straight ahead, 0 sideways or backwards."""
    vx, vy = lin_vel_body[0], lin_vel_body[1]
    return jnp.maximum(0.0, vx / (jnp.sqrt(vx * vx + vy * vy) + eps))


def instinct(x: RewardInputs, sign: float, w: RoleRewardWeights, cfg: RewardConfig):
    """eq. 15 (unweighted). sign = -1 for the predator (closing the gap pays), +1 for the prey.
    `cfg.head_first_gates`: "gain" leaves a loss of the gap unscaled by a.
    `cfg.instinct_progress`: "linear" pays +-lambda d' in place of e^(+-lambda d') - 1, so a gain
    and a loss of the gap weigh the same."""
    gap_rate = jnp.clip(x.gap_rate, -w.gap_rate_clip_mps, w.gap_rate_clip_mps)  # eq. 13
    a = head_first_factor(x.lin_vel_body, cfg.head_first_eps_mps)
    rate = sign * w.instinct_lambda_s_per_m * gap_rate
    progress = rate if cfg.instinct_progress == "linear" else jnp.exp(rate) - 1.0
    if cfg.head_first_gates == "gain":
        return w.instinct_baseline + a * jnp.maximum(progress, 0.0) + jnp.minimum(progress, 0.0)
    return w.instinct_baseline + a * progress


# Each table: term name -> f(inputs, role weights, config); the weight is the role's field of
# that name (sim/game_config.py).
SHAPING = {
    "predator": {"instinct": lambda x, w, cfg: instinct(x, -1.0, w, cfg)},
    "prey": {"instinct": lambda x, w, cfg: instinct(x, +1.0, w, cfg)},
}

# --- sparse events (eqs. 16-18, Appendix B) -------------------------------------------------

_f = lambda b: b.astype(jnp.float32)  # noqa: E731

SPARSE = {
    "predator": {
        # Time-discounted catch: the earlier the capture, the larger (x (T - t) / T).
        "catch": lambda x, w, cfg: _f(x.caught) * x.time_to_go,
        "fall": lambda x, w, cfg: _f(x.fell),
    },
    "prey": {
        "caught": lambda x, w, cfg: _f(x.caught),
        "safe_zone": lambda x, w, cfg: _f(x.safe_zone),
        "survival": lambda x, w, cfg: _f(x.timeout),
        "fall": lambda x, w, cfg: _f(x.fell),
    },
}

# --- regularization (Appendix B, Table 5), both roles ---------------------------------------

REGULARIZATION = {
    "lin_vel_z": lambda x, w, cfg: jnp.square(x.lin_vel_body[2]),
    "ang_vel_xy": lambda x, w, cfg: jnp.sum(jnp.square(x.ang_vel_body[:2])),
    "orientation": lambda x, w, cfg: jnp.sum(jnp.square(x.gravity_body[:2])),
    "joint_acc": lambda x, w, cfg: jnp.sum(jnp.square((x.joint_vel - x.prev_joint_vel) / x.ctrl_dt_s)),
    "collision": lambda x, w, cfg: jnp.sum(_f(x.penalized_contact_force > 0.1)),
    "action_rate": lambda x, w, cfg: jnp.sum(jnp.square(x.action - x.prev_action)),
    "torque_rate": lambda x, w, cfg: jnp.sum(jnp.square(x.torque - x.prev_torque)),
    "torque": lambda x, w, cfg: jnp.sum(jnp.square(x.torque)),
    "hip_deviation": lambda x, w, cfg: jnp.sum(
        jnp.abs(x.joint_pos[jnp.array(HIP_JOINTS)] - DEFAULT_JOINT_POS[list(HIP_JOINTS)])),
    "joint_deviation": lambda x, w, cfg: jnp.sum(jnp.abs(x.joint_pos - DEFAULT_JOINT_POS)),
    "foot_stumble": lambda x, w, cfg: _f(
        jnp.any(x.foot_force_tangential > 4.0 * jnp.abs(x.foot_force_normal))),
    "obstacle_contact": lambda x, w, cfg: jnp.sum(_f(x.obstacle_contact_force > 0.1)),
}


def _table(table, x, w, cfg):
    dt = x.ctrl_dt_s if cfg.scale_by_dt else 1.0
    return {name: getattr(w, name) * dt * fn(x, w, cfg) for name, fn in table.items()}


def role_rewards(role: str, x: RewardInputs, cfg: RewardConfig):
    """-> ({group: scalar}, {metric name: scalar}) for one role in one env."""
    w = cfg.weights(role)
    terms = {
        "shaping": _table(SHAPING[role], x, w, cfg),
        "sparse": _table(SPARSE[role], x, w, cfg),
        "regularization": _table(REGULARIZATION, x, w, cfg),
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
