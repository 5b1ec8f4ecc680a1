"""Small trajectories: what an actor sends per role, and how a learner rebuilds PPO's inputs.

Per agent-step only the raw per-step features travel (every critic slot except the 10-frame
proprio history and the constant role one-hot), in float16, with the float16 action, the
behaviour log-probability (float32), the three reward groups (float16) and one flag byte. The
learner rebuilds each step's history from the rollout itself plus the window the rollout
started with (H-1 frames per env, sent once), following the env's own rule: a reset fills the
history with the reset frame, every step shifts in the newest frame. Final states of truncated
(timed-out) steps, needed to bootstrap them, travel as a short list; the observation after the
last step travels once per env.

Because the learner sees float16-rounded observations and actions, the actor recomputes the
behaviour log-probability on exactly what the learner will rebuild (`CompactTrajectory.
with_behaviour_log_prob`), so on fresh data PPO's ratio is 1 on the learner too.

Vision variants add a `VisionCompact` (arrays named `vision/...` on the wire): the estimator
output the actor acted on (its latent and visibility, float16: the learner cannot recompute it
without the behaviour estimator), the LiDAR range codes (one byte per ray, as the env keeps
them), visibility, the estimator targets and the memory at the window's start. That is ~3.9 kB
per agent-step with the default 3600 rays, so vision trajectories are ~15x larger than
privileged ones.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sim import observations
from sim.env import ROLE_ONE_HOT
from sim.observations import PROPRIO_WIDTH
from sim.rollout import RoleTrajectory

NOT_SENT = ("proprio_history", "role")
TERMINATED_BIT, TRUNCATED_BIT = 1, 2


class CompactTrajectory(NamedTuple):
    """One role's rollout as it travels; T steps, B envs, F per-step features."""

    features: jax.Array  # [T, B, F] float16
    history0: jax.Array  # [B, H-1, 33] float16: the history frames before step 0
    action: jax.Array  # [T, B, 12] float16
    log_prob: jax.Array  # [T, B] float32, behaviour log-prob of the float16 action
    reward: jax.Array  # [T, B, 3] float16
    flags: jax.Array  # [T, B] uint8: 1 terminated, 2 truncated
    bootstrap_features: jax.Array  # [B, F] float16: the observation after the last step
    truncated_index: jax.Array  # [K] int32: flat t * B + b of the truncated steps
    truncated_features: jax.Array  # [K, F] float16: their final states


# Which axis of each field is the env axis (None: not per env), for anything that joins or
# splits trajectories along the envs (the learner's batching, its data-parallel sharding).
ENV_AXIS = {"features": 1, "history0": 0, "action": 1, "log_prob": 1, "reward": 1, "flags": 1,
            "bootstrap_features": 0, "truncated_index": None, "truncated_features": None}


class Layout:
    """Where each slot sits in the full obs and in the compact features (from the slot table)."""

    def __init__(self, ocfg: observations.ObservationConfig, variant: str, role_one_hot):
        self.history_len = ocfg.history_len
        self.critic_slots = observations.critic_slots(ocfg)
        self.actor_slots = observations.variant_slots(ocfg, variant)
        self.critic_offsets = observations.slot_offsets(self.critic_slots)
        self.sent = tuple(s for s in self.critic_slots if s.name not in NOT_SENT)
        self.sent_offsets = observations.slot_offsets(self.sent)
        self.feature_index = np.concatenate(
            [np.arange(self.critic_offsets[s.name].start, self.critic_offsets[s.name].stop) for s in self.sent]
        )
        proprio_names = ("base_lin_vel", "base_ang_vel", "projected_gravity", "joint_pos", "joint_vel")
        self.proprio_index = np.concatenate(
            [np.arange(self.sent_offsets[n].start, self.sent_offsets[n].stop) for n in proprio_names]
        )
        assert len(self.proprio_index) == PROPRIO_WIDTH
        self.role_one_hot = jnp.asarray(role_one_hot, jnp.float32)
        self.num_features = len(self.feature_index)
        self.actor_width = observations.width(self.actor_slots)
        self.critic_width = observations.width(self.critic_slots)

    @classmethod
    def of(cls, config, role: str) -> "Layout":
        """The layout of `role`'s trajectories in the game `config` (sim.env.EnvConfig): the one
        builder the actor and the learner share, so the two sides agree by construction."""
        return cls(config.observation, config.obs, ROLE_ONE_HOT[role])

    # --- actor side ---

    def features_of(self, critic_obs):
        return critic_obs[..., self.feature_index]

    def history_of(self, critic_obs):
        """[..., nc] -> [..., H, 33]."""
        h = critic_obs[..., self.critic_offsets["proprio_history"]]
        return h.reshape(h.shape[:-1] + (self.history_len, PROPRIO_WIDTH))

    # --- both sides ---

    def assemble(self, features, history):
        """features [..., F], history [..., H, 33] -> (actor obs, critic obs) in slot order."""
        parts = {s.name: features[..., self.sent_offsets[s.name]] for s in self.sent}
        parts["proprio_history"] = history.reshape(history.shape[:-2] + (-1,))
        parts["role"] = jnp.broadcast_to(self.role_one_hot, features.shape[:-1] + (2,))
        critic = jnp.concatenate([parts[s.name] for s in self.critic_slots], -1)
        actor = jnp.concatenate([parts[s.name] for s in self.actor_slots], -1)
        return actor, critic


class VisionCompact(NamedTuple):
    """One role's vision data as it travels; T steps, B envs."""

    actor_extra: jax.Array  # [T, B, E] float16: sg(latent) and visibility the actor acted on
    lidar: jax.Array  # [T, B, K] uint8 range codes
    visible: jax.Array  # [T, B] uint8
    target: jax.Array  # [T, B, 6] float16
    memory0: jax.Array  # [B, G] float16


VISION_ENV_AXIS = {"actor_extra": 1, "lidar": 1, "visible": 1, "target": 1, "memory0": 0}

VISION_PREFIX = "vision/"


def compact_vision(env_actor_width: int, traj: RoleTrajectory, vision: dict) -> VisionCompact:
    return VisionCompact(
        actor_extra=traj.actor_obs[..., env_actor_width:].astype(jnp.float16),
        lidar=vision["lidar"].astype(jnp.uint8),
        visible=(vision["visible"] > 0.5).astype(jnp.uint8),
        target=vision["target"].astype(jnp.float16),
        memory0=vision["memory0"].astype(jnp.float16),
    )


def estimator_inputs(v: VisionCompact) -> dict:
    """What travelled -> the rollout's per-role vision dict (float32; lidar stays range codes):
    the estimator's training inputs on the learner, as the fused trainer has them."""
    return {"lidar": v.lidar, "visible": v.visible.astype(jnp.float32),
            "target": v.target.astype(jnp.float32), "memory0": v.memory0.astype(jnp.float32)}


def vision_to_arrays(v: VisionCompact) -> dict[str, np.ndarray]:
    return {VISION_PREFIX + name: np.asarray(value) for name, value in v._asdict().items()}


def vision_wire_shapes(T: int, B: int, extra: int, rays: int, memory: int) -> dict[str, tuple[tuple, type]]:
    """Each VisionCompact field's (shape, dtype) on the wire for a T x B rollout."""
    return {"actor_extra": ((T, B, extra), np.float16), "lidar": ((T, B, rays), np.uint8),
            "visible": ((T, B), np.uint8), "target": ((T, B, 6), np.float16), "memory0": ((B, memory), np.float16)}


def vision_from_arrays(arrays: dict[str, np.ndarray], T: int, B: int, extra: int, rays: int, memory: int) -> VisionCompact:
    """Wire arrays -> VisionCompact; raises ValueError on a missing array or a wrong shape or dtype."""
    out = {}
    for name, (shape, dtype) in vision_wire_shapes(T, B, extra, rays, memory).items():
        a = arrays.get(VISION_PREFIX + name)
        if a is None:
            raise ValueError(f"vision trajectory lacks {VISION_PREFIX + name}")
        if tuple(a.shape) != shape or a.dtype != dtype:
            raise ValueError(f"{VISION_PREFIX + name} is {a.dtype}{tuple(a.shape)}, expected {np.dtype(dtype)}{shape}")
        out[name] = a
    return VisionCompact(**out)


def compact(layout: Layout, traj: RoleTrajectory, terminated, truncated, max_truncated: int) -> CompactTrajectory:
    """RoleTrajectory (full obs, float32) -> CompactTrajectory. Jit-able: the truncated list is
    padded to max_truncated entries with index -1 (receivers drop those)."""
    T, B = terminated.shape
    features = layout.features_of(traj.critic_obs).astype(jnp.float16)
    history0 = layout.history_of(traj.critic_obs[0])[:, :-1].astype(jnp.float16)
    flat_trunc = truncated.reshape(-1) > 0
    (idx,) = jnp.nonzero(flat_trunc, size=max_truncated, fill_value=-1)
    final = layout.features_of(traj.final_critic_obs).reshape(T * B, -1)
    return CompactTrajectory(
        features=features,
        history0=history0,
        action=traj.action.astype(jnp.float16),
        log_prob=traj.log_prob.astype(jnp.float32),
        reward=traj.reward.astype(jnp.float16),
        flags=((terminated > 0) * TERMINATED_BIT + (truncated > 0) * TRUNCATED_BIT).astype(jnp.uint8),
        bootstrap_features=layout.features_of(traj.bootstrap_critic_obs).astype(jnp.float16),
        truncated_index=idx.astype(jnp.int32),
        truncated_features=final[jnp.maximum(idx, 0)].astype(jnp.float16),
    )


def rebuild(layout: Layout, c: CompactTrajectory, vision: VisionCompact | None = None):
    """CompactTrajectory (+ its VisionCompact) -> (RoleTrajectory in float32, terminated [T, B],
    truncated [T, B]); with vision the actor obs ends with the estimator output it acted on."""
    features = c.features.astype(jnp.float32)
    T, B, _ = features.shape
    H = layout.history_len
    terminated = (c.flags & TERMINATED_BIT) > 0
    truncated = (c.flags & TRUNCATED_BIT) > 0
    done = terminated | truncated
    x = features[..., layout.proprio_index]  # [T, B, 33]
    frames = jnp.concatenate([jnp.swapaxes(c.history0.astype(jnp.float32), 0, 1), x], 0)  # [H-1+T, B, 33]
    # The obs at step t is a reset obs when step t-1 ended an episode; its history then starts
    # at that frame. start[t] = frame index of the current episode's first frame (or 0).
    is_reset = jnp.concatenate([jnp.zeros((1, B), bool), done[:-1]], 0)
    steps = jnp.arange(T)[:, None] + (H - 1)
    start = jax.lax.cummax(jnp.where(is_reset, steps, 0), axis=0)  # [T, B]
    k = jnp.arange(H)
    idx = jnp.maximum(jnp.arange(T)[:, None, None] + k[None, None, :], start[..., None])  # [T, B, H]
    history = frames[idx, jnp.arange(B)[None, :, None]]  # [T, B, H, 33]
    actor_obs, critic_obs = layout.assemble(features, history)
    if vision is not None:
        actor_obs = jnp.concatenate([actor_obs, vision.actor_extra.astype(jnp.float32)], -1)

    # The observation after the last step: a reset obs if the last step ended an episode.
    boot_features = c.bootstrap_features.astype(jnp.float32)
    boot_x = boot_features[..., layout.proprio_index]
    shifted = jnp.concatenate([history[-1][:, 1:], boot_x[:, None]], 1)
    boot_history = jnp.where(done[-1][:, None, None], jnp.repeat(boot_x[:, None], H, 1), shifted)
    _, bootstrap_critic = layout.assemble(boot_features, boot_history)

    # Final states of truncated steps: history shifted by one with the final frame appended.
    final_critic = jnp.concatenate([critic_obs[1:], bootstrap_critic[None]], 0)
    valid = c.truncated_index >= 0
    flat = jnp.maximum(c.truncated_index, 0)
    t_idx, b_idx = flat // B, flat % B
    trunc_features = c.truncated_features.astype(jnp.float32)
    trunc_x = trunc_features[..., layout.proprio_index]
    trunc_history = jnp.concatenate([history[t_idx, b_idx][:, 1:], trunc_x[:, None]], 1)
    _, trunc_critic = layout.assemble(trunc_features, trunc_history)
    # Padding entries (index -1) point past the end and are dropped by the scatter.
    t_idx = jnp.where(valid, t_idx, T)
    final_critic = final_critic.at[t_idx, b_idx].set(trunc_critic, mode="drop")

    traj = RoleTrajectory(
        actor_obs=actor_obs,
        critic_obs=critic_obs,
        action=c.action.astype(jnp.float32),
        log_prob=c.log_prob,
        reward=c.reward.astype(jnp.float32),
        final_critic_obs=final_critic,
        bootstrap_critic_obs=bootstrap_critic,
    )
    return traj, terminated.astype(jnp.float32), truncated.astype(jnp.float32)


def with_behaviour_log_prob(layout: Layout, c: CompactTrajectory, networks, params,
                            vision: VisionCompact | None = None) -> CompactTrajectory:
    """Recomputes the behaviour log-prob on the float16 action and the rebuilt observation, i.e.
    exactly what the learner will evaluate."""
    from sim.networks import gaussian_log_prob

    traj, _, _ = rebuild(layout, c, vision)
    mean, log_std = networks.distribution(params, traj.actor_obs)
    return c._replace(log_prob=gaussian_log_prob(c.action.astype(jnp.float32), mean, log_std))


def for_learner(layout: Layout, traj: RoleTrajectory, terminated, truncated, max_truncated: int, networks, params,
                vision: VisionCompact | None = None) -> CompactTrajectory:
    """A role's rollout as it travels to its learner: compacted, with the behaviour log-prob
    recomputed on what the learner will rebuild. The actor pool's one path, so that the
    benchmarks that check it (compaction_check.py, lag_stability.py) check the same one."""
    c = compact(layout, traj, terminated, truncated, max_truncated)
    return with_behaviour_log_prob(layout, c, networks, params, vision)


# --- the truncated-step list: padded to a fixed length on the card, unpadded on the wire ---


def unpadded_truncations(c: CompactTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """The real entries of the truncated-step list (the -1 padding dropped): (index, features)."""
    idx = np.asarray(c.truncated_index)
    valid = idx >= 0
    return idx[valid].astype(np.int32), np.asarray(c.truncated_features)[valid]


def padded_truncations(idx: np.ndarray, features: np.ndarray, size: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The list padded with index -1 to `size` entries (one compiled shape for the learner)."""
    pad = size - len(idx)
    return (np.concatenate([np.asarray(idx, np.int32), -np.ones(pad, np.int32)]),
            np.concatenate([np.asarray(features, np.float16), np.zeros((pad, width), np.float16)]))


def join(items: list[CompactTrajectory]) -> CompactTrajectory:
    """Trajectories side by side along the env axis (same T, any env counts), the truncated
    steps' flat indices re-based onto the joined envs; the list keeps the sum of their lengths."""
    if len(items) == 1:
        return items[0]
    out = {name: np.concatenate([getattr(c, name) for c in items], axis=axis)
           for name, axis in ENV_AXIS.items() if axis is not None}
    widths = [c.log_prob.shape[1] for c in items]
    total_b, offsets = sum(widths), np.cumsum([0, *widths[:-1]])
    idx, feats = [], []
    for c, B, offset in zip(items, widths, offsets):
        flat, f = unpadded_truncations(c)
        idx.append((flat // B) * total_b + flat % B + offset)
        feats.append(f)
    out["truncated_index"], out["truncated_features"] = padded_truncations(
        np.concatenate(idx), np.concatenate(feats), sum(len(c.truncated_index) for c in items),
        items[0].truncated_features.shape[-1])
    return CompactTrajectory(**out)


def join_vision(items: list[VisionCompact]) -> VisionCompact:
    """Vision fields side by side along their env axes (what `join` does for the rest)."""
    if len(items) == 1:
        return items[0]
    return VisionCompact(**{name: np.concatenate([getattr(v, name) for v in items], axis=axis)
                            for name, axis in VISION_ENV_AXIS.items()})


def join_with_vision(items: list[tuple]) -> tuple:
    """(CompactTrajectory, VisionCompact | None) pairs (what a learner batches) -> one pair."""
    vision = None if items[0][1] is None else join_vision([v for _, v in items])
    return join([c for c, _ in items]), vision


def to_arrays(c: CompactTrajectory) -> dict[str, np.ndarray]:
    """Host numpy arrays for the wire; the padded (-1) truncation entries are dropped."""
    arrays = {name: np.asarray(value) for name, value in c._asdict().items()}
    arrays["truncated_index"], arrays["truncated_features"] = unpadded_truncations(c)
    return arrays


def wire_shapes(layout: Layout, T: int, B: int) -> dict[str, tuple[tuple, type]]:
    """Each per-env CompactTrajectory field's (shape, dtype) on the wire for a T x B rollout
    (the dtypes `compact` writes; the truncated list aside)."""
    F, H = layout.num_features, layout.history_len
    return {"features": ((T, B, F), np.float16), "history0": ((B, H - 1, PROPRIO_WIDTH), np.float16),
            "action": ((T, B, 12), np.float16), "log_prob": ((T, B), np.float32), "reward": ((T, B, 3), np.float16),
            "flags": ((T, B), np.uint8), "bootstrap_features": ((B, F), np.float16)}


def from_arrays(arrays: dict[str, np.ndarray], layout: Layout, max_truncated: int) -> CompactTrajectory:
    """Wire arrays -> CompactTrajectory with the truncation list padded back to max_truncated
    (so the learner's jitted rebuild sees one shape). Raises ValueError on inconsistent shapes."""
    names = CompactTrajectory._fields
    missing = [n for n in names if n not in arrays]
    if missing:
        raise ValueError(f"trajectory lacks {missing}")
    T, B, F = arrays["features"].shape
    for name, (shape, _) in wire_shapes(layout, T, B).items():
        if tuple(arrays[name].shape) != shape:
            raise ValueError(f"{name} has shape {tuple(arrays[name].shape)}, expected {shape}")
    k = arrays["truncated_index"].shape[0]
    if arrays["truncated_features"].shape != (k, layout.num_features) or k > max_truncated:
        raise ValueError("truncated list has the wrong shape or is too long")
    if k and (arrays["truncated_index"].min() < 0 or arrays["truncated_index"].max() >= T * B):
        raise ValueError("truncated index out of range")
    idx, feats = padded_truncations(arrays["truncated_index"], arrays["truncated_features"], max_truncated, F)
    return CompactTrajectory(**{**{n: arrays[n] for n in names}, "truncated_index": idx, "truncated_features": feats})


def zeros(layout: Layout, T: int, B: int, max_truncated: int) -> CompactTrajectory:
    """A trajectory of zeros with the shapes and dtypes `from_arrays` gives the learner for an
    actor's T x B rollout (no truncated step: the list is all padding): what a learner compiles
    its update on before the first real one arrives."""
    F = layout.num_features
    idx, feats = padded_truncations(np.zeros(0, np.int32), np.zeros((0, F), np.float16), max_truncated, F)
    fields = {name: np.zeros(shape, dtype) for name, (shape, dtype) in wire_shapes(layout, T, B).items()}
    return CompactTrajectory(**fields, truncated_index=idx, truncated_features=feats)


def vision_zeros(T: int, B: int, extra: int, rays: int, memory: int) -> VisionCompact:
    """`zeros`' vision part, in `vision_from_arrays`' shapes and dtypes."""
    return VisionCompact(**{name: np.zeros(shape, dtype)
                            for name, (shape, dtype) in vision_wire_shapes(T, B, extra, rays, memory).items()})


def bytes_per_agent_step(arrays: dict[str, np.ndarray], T: int, B: int) -> float:
    return sum(a.nbytes for a in arrays.values()) / (T * B)
